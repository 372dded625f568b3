"""Gradient policies of a rollout: what ``jax.grad`` of the loop sees, passed as
``Simulator.rollout_fn(..., gradients=(Truncate(50), Detach((0,))))``.

A policy changes no value: at each step it replaces parts of the loop's state (:class:`~lstmac.core.loop.LoopState`)
by the same values with their gradient stopped.  The loop applies the policies in order at the start of
every step.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import equinox as eqx

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp

if TYPE_CHECKING:
    from lstmac.core.loop import LoopState

__all__ = ["GradientPolicy", "Truncate", "Detach", "check_policies"]


class GradientPolicy(eqx.Module):
    """Interface: ``apply(state, k)`` returns the state at step ``k`` with some gradients stopped."""

    def apply(self, state: LoopState, k: Array) -> LoopState:
        raise NotImplementedError


class Truncate(GradientPolicy):
    """Truncated backpropagation: every ``every`` steps the gradient stops at the loop's state (the
    plant, the reference model, every component, the actuator, the delay lines), so that ``jax.grad``
    sees windows of that many steps.

    Arguments:
        every: steps per window (a positive integer).
    """

    every: int = eqx.field(static=True)

    def __check_init__(self) -> None:
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise ConfigError(f"Truncate(every) takes a whole number of steps >= 1, got {self.every!r}")

    def apply(self, state: LoopState, k: Array) -> LoopState:
        cut = (k % self.every) == 0

        def keep(a: Any) -> Any:
            return jnp.where(cut, jax.lax.stop_gradient(a), a)

        ode, discs, a_prev, delays = jax.tree.map(keep, (state.ode, state.discs, state.a_prev, state.delays))
        return dataclasses.replace(state, ode=ode, discs=discs, a_prev=a_prev, delays=delays)


class Detach(GradientPolicy):
    """The named components' own states carry no gradient from one step to the next (``jax.grad``
    treats them as given at each step).

    Arguments:
        components: indices of the loop's components.
    """

    components: tuple[int, ...] = eqx.field(static=True, converter=lambda js: tuple(sorted({int(j) for j in js})))

    def apply(self, state: LoopState, k: Array) -> LoopState:
        sg = jax.lax.stop_gradient
        conts = tuple(sg(c) if j in self.components else c for j, c in enumerate(state.ode.conts))
        discs = tuple(sg(d) if j in self.components else d for j, d in enumerate(state.discs))
        return dataclasses.replace(state, ode=dataclasses.replace(state.ode, conts=conts), discs=discs)


def check_policies(policies: Sequence[Any], n_components: int) -> tuple[GradientPolicy, ...]:
    """The policies as a tuple, each checked against a loop of ``n_components`` components."""
    out = tuple(policies)
    for p in out:
        if not isinstance(p, GradientPolicy):
            raise ConfigError(f"gradients takes GradientPolicy objects (Truncate, Detach), got {type(p).__name__}")
        if isinstance(p, Detach) and any(not 0 <= j < n_components for j in p.components):
            raise ConfigError(f"Detach names components {list(p.components)}, the loop has {n_components}")
    return out
