"""A GRU network for the compensator (gates r, z, n as in ``torch.nn.GRU``), a drop-in for the LSTM.

    r  = sigma(W_ir x + b_ir + W_hr h + b_hr)
    z  = sigma(W_iz x + b_iz + W_hz h + b_hz)
    n  = tanh (W_in x + b_in + r * (W_hn h + b_hn))
    h' = (1 - z) * n + z * h,        u = W_fc h + b_fc

Trained by the same method and recipe as the LSTM (``[train] network = "gru"``); its
backward pass is JAX's own through the scan (no recorded internals).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac.controllers.networks._base import MAX_HIDDEN, RecurrentNetwork, check_sizes, glorot

__all__ = ["GRUNet", "MAX_HIDDEN"]


class GRUNet(RecurrentNetwork):
    """One GRU layer and a linear output layer (kind ``gru``); Glorot weights, zero biases.

    Arguments:
        input_size, hidden_size, output_size: sizes (as :class:`LSTMNet`).
        key: PRNG key.
    """

    kind: ClassVar[str] = "gru"
    weight_ih: Array  # (3h, in), rows r, z, n
    weight_hh: Array  # (3h, h)
    bias_ih: Array  # (3h,)
    bias_hh: Array  # (3h,)
    head_w: Array  # (out, h)
    head_b: Array  # (out,)

    def __init__(self, input_size: int, hidden_size: int = 128, output_size: int = 1, *, key: Array) -> None:
        check_sizes("GRU", input_size, hidden_size, output_size, gates=3)
        k1, k2, k3 = jax.random.split(key, 3)
        h = hidden_size
        self.weight_ih = glorot(k1, (3 * h, input_size))
        self.weight_hh = glorot(k2, (3 * h, h))
        self.bias_ih = jnp.zeros(3 * h)
        self.bias_hh = jnp.zeros(3 * h)
        self.head_w = glorot(k3, (output_size, h))
        self.head_b = jnp.zeros(output_size)

    @property
    def input_size(self) -> int:
        return int(self.weight_ih.shape[1])

    @property
    def hidden_size(self) -> int:
        return int(self.weight_hh.shape[1])

    @property
    def output_size(self) -> int:
        return int(self.head_w.shape[0])

    @property
    def input_weight(self) -> Array:
        return self.weight_ih

    @property
    def input_bias(self) -> Array:
        return self.bias_ih

    def init_state(self) -> Array:
        return jnp.zeros(self.hidden_size, dtype=self.weight_hh.dtype)

    def step_projected(self, proj: Array, state: Array) -> tuple[Array, Array, dict]:
        hs = self.hidden_size
        gh = self.weight_hh @ state + self.bias_hh
        r = jax.nn.sigmoid(proj[:hs] + gh[:hs])
        z = jax.nn.sigmoid(proj[hs : 2 * hs] + gh[hs : 2 * hs])
        n = jnp.tanh(proj[2 * hs :] + r * gh[2 * hs :])
        h = (1.0 - z) * n + z * state
        return self.head_w @ h + self.head_b, h, {}

    def sequence(self, xs: Array, record: dict[str, Array] | None = None) -> Array:
        proj = xs @ self.weight_ih.T + self.bias_ih

        def body(h: Array, p: Array) -> tuple[Array, Array]:
            u, h, _ = self.step_projected(p, h)
            return h, u

        _, out = jax.lax.scan(body, self.init_state(), proj)
        return out

    def weight_mask(self) -> GRUNet:
        mask = jax.tree.map(lambda _: False, self)
        return eqx.tree_at(lambda p: (p.weight_ih, p.weight_hh, p.head_w), mask, (True, True, True))

    def warm_start(self, source: RecurrentNetwork) -> GRUNet:
        W = self._padded_input_weights(source)
        return eqx.tree_at(
            lambda n: (n.weight_ih, n.weight_hh, n.bias_ih, n.bias_hh, n.head_w, n.head_b),
            self,
            (W, source.weight_hh, source.bias_ih, source.bias_hh, source.head_w, source.head_b),
        )

    def with_input_weights(self, weight: Array) -> GRUNet:
        if weight.shape != self.weight_ih.shape:
            raise ConfigError(f"input weights must have shape {self.weight_ih.shape}, got {weight.shape}")
        return eqx.tree_at(lambda n: n.weight_ih, self, weight)

    def output_layer(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.head_w), np.asarray(self.head_b)
