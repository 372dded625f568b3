"""The interface of the recurrent networks that a compensator runs (a strategy object).

A network maps a sequence of inputs to outputs through a recurrent state.  The
compensator (:class:`lstmac.controllers.compensator.Compensator`) owns everything
around it: normalisation, sampling and hold, zero-error offset, gain, rate-flag input
and the output bound.  A network provides:

* an input projection ``input_weight @ x + input_bias`` (the compensator splits it into
  a constant and a few scaled rows, see ``Compensator.prepare``);
* :meth:`step_projected` from a precomputed projection, returning the internals (e.g. gates) that
  training reuses to skip a second forward pass;
* :meth:`sequence` over a whole recorded sequence, differentiable (training);
* which weights are regularised, a warm start from a smaller-input network, the bound
  of its output layer (Remark 8), and its hyper-parameters for model folders.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp

__all__ = ["RecurrentNetwork", "glorot", "check_sizes", "MAX_HIDDEN"]

PyTree = Any

#: The largest network: an LSTM's recurrent matrix is then 4h x h = 0.5 GiB in float64.
MAX_HIDDEN = 4096


def glorot(key: Array, shape: tuple[int, int]) -> Array:
    """Glorot-uniform (Xavier) weights of shape (fan_out, fan_in), float64."""
    fan_out, fan_in = shape
    lim = math.sqrt(6.0 / (fan_in + fan_out))
    return jax.random.uniform(key, shape, minval=-lim, maxval=lim, dtype=jnp.float64)


def check_sizes(name: str, input_size: Any, hidden_size: Any, output_size: Any, gates: int) -> None:
    """Positive integer sizes, and a hidden size whose recurrent matrix (gates h x h) fits the limit."""
    for what, value in (("input_size", input_size), ("hidden_size", hidden_size), ("output_size", output_size)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ConfigError(f"{name} {what} must be a positive integer, got {value!r}")
    if hidden_size > MAX_HIDDEN:
        need = 8 * gates * hidden_size * (hidden_size + input_size) / 2**30
        raise ConfigError(
            f"{name} with {hidden_size} hidden units needs "
            f"{need:.1f} GiB for its recurrent weights alone; lstmac allows at most {MAX_HIDDEN} "
            "(set train.hidden_size lower)"
        )


class RecurrentNetwork(eqx.Module):
    """Base class of the compensator's networks (see the module docstring)."""

    kind: ClassVar[str] = ""

    # sizes --------------------------------------------------------------
    @property
    def input_size(self) -> int:
        raise NotImplementedError

    @property
    def hidden_size(self) -> int:
        raise NotImplementedError

    @property
    def output_size(self) -> int:
        raise NotImplementedError

    def hyperparameters(self) -> dict[str, Any]:
        """What rebuilds the network's shapes (:meth:`create`), for model folders."""
        return {"input_size": self.input_size, "hidden_size": self.hidden_size, "output_size": self.output_size}

    @classmethod
    def create(cls, input_size: int, hidden_size: int, output_size: int, *, key: Array) -> RecurrentNetwork:
        """A freshly initialised network of these sizes."""
        return cls(input_size, hidden_size, output_size, key=key)  # type: ignore[call-arg]

    # the input projection --------------------------------------------------
    @property
    def input_weight(self) -> Array:
        """The matrix applied to the input (rows: pre-activations, columns: inputs)."""
        raise NotImplementedError

    @property
    def input_bias(self) -> Array:
        raise NotImplementedError

    # running -------------------------------------------------------------
    def init_state(self) -> PyTree:
        """The zero recurrent state."""
        raise NotImplementedError

    def internal_signals(self) -> dict[str, tuple[int, ...]]:
        """Names and shapes of the internals :meth:`step_projected` returns (recorded for training)."""
        return {}

    def step_projected(self, proj: Array, state: PyTree) -> tuple[Array, PyTree, dict[str, Array]]:
        """One sample from the input projection: ``(output, new state, internals)``."""
        raise NotImplementedError

    def sequence(self, xs: Array, record: dict[str, Array] | None = None) -> Array:
        """Outputs (N, output_size) for inputs (N, input_size) from the zero state.

        ``record``: the internals the closed loop recorded for exactly these inputs and
        weights, so that only the backward pass is computed.
        """
        raise NotImplementedError

    # training ------------------------------------------------------------
    def weight_mask(self) -> PyTree:
        """The same tree with True on weight matrices (regularised), False on biases."""
        raise NotImplementedError

    def warm_start(self, source: RecurrentNetwork) -> RecurrentNetwork:
        """These shapes, initialised from a trained ``source`` with the same hidden and output
        sizes; extra inputs start with zero weights (so the result first behaves like ``source``)."""
        raise NotImplementedError

    def _padded_input_weights(self, source: RecurrentNetwork) -> Array:
        """The checks of a warm start, and ``source``'s input matrix with zero columns for the extra inputs."""
        if type(source) is not type(self):
            raise ConfigError(f"cannot warm start a {type(self).__name__} from a {type(source).__name__}")
        if (source.hidden_size, source.output_size) != (self.hidden_size, self.output_size):
            raise ConfigError(
                f"cannot warm start a {self.hidden_size}-unit {self.kind.upper()} from a {source.hidden_size}-unit one"
            )
        extra = self.input_size - source.input_size
        if extra < 0:
            raise ConfigError(
                f"cannot warm start a {self.input_size}-input {self.kind.upper()} from a {source.input_size}-input one"
            )
        W = source.input_weight
        return jnp.concatenate([W, jnp.zeros((W.shape[0], extra), dtype=W.dtype)], axis=1)

    def with_input_weights(self, weight: Array) -> RecurrentNetwork:
        """The same network with another input matrix (e.g. one input's column set to zero)."""
        raise NotImplementedError

    # Remark 8 --------------------------------------------------------------
    def output_layer(self) -> tuple[np.ndarray, np.ndarray]:
        """``(W_fc, b_fc)`` of the linear output layer."""
        raise NotImplementedError

    def output_bound(self) -> float:
        """Remark 8: ``|u| <= |W_fc|_F sqrt(n_h) + |b_fc|`` (the hidden state lies in [-1, 1])."""
        W, b = self.output_layer()
        return float(np.linalg.norm(W) * math.sqrt(self.hidden_size) + np.linalg.norm(b))
