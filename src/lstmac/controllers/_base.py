"""The component interface: pluggable controllers with their own state in the scan.

The simulator computes ``u = u_bl + sum of every component signal named u_*``.
A component owns a continuous state (integrated by the solver together with the
plant, e.g. the ANN weights) and a discrete state (updated once per step before
integration, e.g. an LSTM sampled every T seconds).  New controllers (MRAC, L1,
a GRU, ...) subclass :class:`Component`; the loop does not change.
"""

from __future__ import annotations

from typing import Any, ClassVar, NamedTuple

import equinox as eqx

from .._jax import Array

__all__ = ["Component", "Context"]

PyTree = Any


class Context(NamedTuple):
    """What a component sees at one evaluation.

    Attributes:
        t: time (s).
        x: augmented state [x_p; x_e] (n,).
        x_m: reference-model state (n,).
        e: tracking error x - x_m (n,).
        x_p: plant state (n_p,).
        r: reference command (s,).
        step: index k of the current step (integer).
        rate_flag: rate-saturation sign of the previous step (m,), -1/0/+1.
        mag_flag: magnitude-saturation sign of the previous step (m,).
    """

    t: Array
    x: Array
    x_m: Array
    e: Array
    x_p: Array
    r: Array
    step: Array
    rate_flag: Array
    mag_flag: Array


class Component(eqx.Module):
    """Base class of controller components.

    Subclasses set ``signals`` (the names they emit; names starting with ``u_``
    are added to the control input) and implement :meth:`evaluate`.
    """

    signals: ClassVar[tuple[str, ...]] = ()

    def init(self, key: Array) -> tuple[PyTree, PyTree]:
        """Initial ``(continuous, discrete)`` states (``None`` for none)."""
        return None, None

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        """Shape of one of this component's signals (default: one value per input)."""
        return (m,)

    def prepare(self, n_steps: int) -> Component:
        """Hook run before a rollout of ``n_steps`` steps (e.g. to precompute a sequence)."""
        return self

    def sample(self, cont: PyTree, disc: PyTree, ctx: Context) -> PyTree:
        """Discrete update at the start of each step; returns the new discrete state."""
        return disc

    def evaluate(self, cont: PyTree, disc: PyTree, ctx: Context) -> tuple[dict[str, Array], PyTree]:
        """Signals and the time derivative of the continuous state at one solver stage."""
        raise NotImplementedError

    def summary(self) -> dict[str, Any]:
        return {"kind": type(self).__name__}
