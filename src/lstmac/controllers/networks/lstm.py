"""The LSTM network of the compensator (paper eqs 22-28, docs/method.md section 1).

A single-layer LSTM (gates i, f, g, o as in ``torch.nn.LSTM``; equinox's
``LSTMCell``) followed by a linear layer to the m inputs:

    out_f = sigma(W_f e_n + R_f h + b_f)          (22)
    c_bar = tanh (W_g e_n + R_g h + b_g)          (23)
    out_i = sigma(W_i e_n + R_i h + b_i)          (24)
    out_o = sigma(W_o e_n + R_o h + b_o)          (25)
    c     = out_f * c + out_i * c_bar             (26)
    h     = out_o * tanh(c)                       (27)
    u     = W_fc h + b_fc                         (28)

It is a network strategy of :class:`lstmac.controllers.compensator.Compensator`, which
owns the normalisation, the sampling and hold, the zero-error offset and the gain.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac.controllers.networks._base import MAX_HIDDEN, RecurrentNetwork, check_sizes, glorot

__all__ = ["LSTMNet", "MAX_HIDDEN", "to_torch_state_dict", "numpy_lstm_reference", "lstm_sequence"]


def _lstm_forward(W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array) -> tuple:
    hs = W_hh.shape[1]
    proj = xs @ W_ih.T + b  # the input projection of all samples at once

    def body(carry: tuple[Array, Array], p: Array) -> tuple:
        h, c = carry
        lin = p + W_hh @ h
        i = jax.nn.sigmoid(lin[:hs])
        f = jax.nn.sigmoid(lin[hs : 2 * hs])
        g = jnp.tanh(lin[2 * hs : 3 * hs])
        o = jax.nn.sigmoid(lin[3 * hs :])
        c_new = f * c + i * g
        tc = jnp.tanh(c_new)
        h_new = o * tc
        return (h_new, c_new), (h_new, c_new, jnp.concatenate([i, f, g, o]), tc)

    _, (H, C, G, TC) = jax.lax.scan(body, (h0, c0), proj)
    return H, C, G, TC


@jax.custom_vjp
def lstm_sequence(W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array) -> Array:
    """Hidden states (N, h) of an LSTM layer over a sequence, gate order i, f, g, o.

    Its backward pass is hand-written BPTT: the reverse scan only propagates the
    state cotangents, and the weight gradients are then three large matrix
    products over the whole sequence, instead of a rank-1 update of every weight
    matrix per step (about 25 % faster on CPU than differentiating the scan).
    """
    return _lstm_forward(W_ih, W_hh, b, xs, h0, c0)[0]


def _lstm_sequence_fwd(W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array) -> tuple:
    H, C, G, TC = _lstm_forward(W_ih, W_hh, b, xs, h0, c0)
    return H, (W_ih, W_hh, xs, h0, c0, H, C, G, TC, b)


def _lstm_sequence_bwd(res: tuple, dH: Array) -> tuple:
    W_ih, W_hh, xs, h0, c0, H, C, G, TC, b = res
    hs = W_hh.shape[1]
    C_prev = jnp.concatenate([c0[None], C[:-1]])

    def body(carry: tuple[Array, Array], inp: tuple) -> tuple:
        dh_next, dc_next = carry
        dh_t, gates, c_prev, tc = inp
        i, f, g, o = gates[:hs], gates[hs : 2 * hs], gates[2 * hs : 3 * hs], gates[3 * hs :]
        dh = dh_t + dh_next
        dc = dc_next + dh * o * (1.0 - tc * tc)
        dlin = jnp.concatenate(
            [dc * g * i * (1.0 - i), dc * c_prev * f * (1.0 - f), dc * i * (1.0 - g * g), dh * tc * o * (1.0 - o)]
        )
        return (dlin @ W_hh, dc * f), dlin

    zeros = jnp.zeros(hs, dtype=W_hh.dtype)  # the weights' dtype (float32 networks stay float32)
    (dh0, dc0), DL = jax.lax.scan(body, (zeros, zeros), (dH, G, C_prev, TC), reverse=True)
    H_prev = jnp.concatenate([h0[None], H[:-1]])
    # cotangents of the primals' dtypes (a no-op when every input has the weights' dtype)
    return tuple(
        g.astype(p.dtype)
        for g, p in zip((DL.T @ xs, DL.T @ H_prev, DL.sum(0), DL @ W_ih, dh0, dc0), (W_ih, W_hh, b, xs, h0, c0))
    )


lstm_sequence.defvjp(_lstm_sequence_fwd, _lstm_sequence_bwd)


@jax.custom_vjp
def lstm_sequence_recorded(
    W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array, G: Array, C: Array
) -> Array:
    """:func:`lstm_sequence` when its forward pass is already known.

    ``G`` (N, 4h, the activated gates i, f, g, o) and ``C`` (N, h, the cell states)
    must be the forward pass of these weights on ``xs``, as recorded by the closed
    loop (:class:`LSTMCompensator` with ``record_internal``); the hidden states are
    rebuilt from them and the backward pass is the same BPTT.  Training uses it to
    skip a second forward pass over the episode.
    """
    hs = W_hh.shape[1]
    return G[:, 3 * hs :] * jnp.tanh(C)


def _recorded_fwd(W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array, G: Array, C: Array) -> tuple:
    hs = W_hh.shape[1]
    TC = jnp.tanh(C)
    H = G[:, 3 * hs :] * TC
    return H, (W_ih, W_hh, xs, h0, c0, H, C, G, TC, b)


def _recorded_bwd(res: tuple, dH: Array) -> tuple:
    grads = _lstm_sequence_bwd(res, dH)
    G, C = res[7], res[6]
    return (*grads, jnp.zeros_like(G), jnp.zeros_like(C))


lstm_sequence_recorded.defvjp(_recorded_fwd, _recorded_bwd)


class LSTMNet(RecurrentNetwork):
    """The trainable network (kind ``lstm``): one LSTM layer and a linear output layer.

    Arguments:
        input_size: 3 for b747 (the error components), 4 with the rate flag.
        hidden_size: hidden units (default 128, paper).
        output_size: m.
        key: PRNG key.  Weights are Glorot-uniform (the paper's Xavier); the gate
            biases are zero except the forget gate's, which is 1 (MATLAB's
            ``unit-forget-gate`` default); the output bias is zero.
    """

    kind: ClassVar[str] = "lstm"
    cell: eqx.nn.LSTMCell
    head: eqx.nn.Linear

    def __init__(self, input_size: int, hidden_size: int = 128, output_size: int = 1, *, key: Array) -> None:
        check_sizes("LSTM", input_size, hidden_size, output_size, gates=4)
        k1, k2, k3, k4 = jax.random.split(key, 4)
        cell = eqx.nn.LSTMCell(input_size, hidden_size, key=k1)
        h = hidden_size
        bias = jnp.zeros(4 * h).at[h : 2 * h].set(1.0)
        cell = eqx.tree_at(
            lambda c: (c.weight_ih, c.weight_hh, c.bias),
            cell,
            (glorot(k2, (4 * h, input_size)), glorot(k3, (4 * h, h)), bias),
        )
        head = eqx.nn.Linear(hidden_size, output_size, key=k4)
        head = eqx.tree_at(
            lambda l: (l.weight, l.bias), head, (glorot(k4, (output_size, hidden_size)), jnp.zeros(output_size))
        )
        self.cell = cell
        self.head = head

    @property
    def input_size(self) -> int:
        return self.cell.input_size

    @property
    def hidden_size(self) -> int:
        return self.cell.hidden_size

    @property
    def output_size(self) -> int:
        return self.head.out_features

    @property
    def input_weight(self) -> Array:
        return self.cell.weight_ih

    @property
    def input_bias(self) -> Array:
        return self.cell.bias

    def init_state(self) -> tuple[Array, Array]:
        zeros = jnp.zeros(self.hidden_size, dtype=self.cell.weight_hh.dtype)
        return zeros, zeros

    def internal_signals(self) -> dict[str, tuple[int, ...]]:
        """``lstm_gates``: the activated gates [i, f, g, o] (4h,); ``lstm_c``: the cell state (h,)."""
        return {"lstm_gates": (4 * self.hidden_size,), "lstm_c": (self.hidden_size,)}

    def step(self, x: Array, state: tuple[Array, Array]) -> tuple[Array, tuple[Array, Array]]:
        """One sample from the raw input: returns ``(u, (h, c))``."""
        h, c = self.cell(x, state)
        return self.head(h), (h, c)

    def step_projected(self, proj: Array, state: tuple[Array, Array]) -> tuple[Array, tuple[Array, Array], dict]:
        """One sample from the input projection ``weight_ih @ x + bias`` (4h,)."""
        h, c = state
        hs = self.hidden_size
        lin = self.cell.weight_hh @ h + proj
        i = jax.nn.sigmoid(lin[:hs])
        f = jax.nn.sigmoid(lin[hs : 2 * hs])
        g = jnp.tanh(lin[2 * hs : 3 * hs])
        o = jax.nn.sigmoid(lin[3 * hs :])
        c = f * c + i * g
        h = o * jnp.tanh(c)
        return self.head(h), (h, c), {"lstm_gates": jnp.concatenate([i, f, g, o]), "lstm_c": c}

    def sequence(self, xs: Array, record: dict[str, Array] | None = None) -> Array:
        """Outputs for an input sequence (N, input_size), starting from zero state.

        ``record``: ``lstm_gates`` (N, 4h) and ``lstm_c`` (N, h), the forward pass recorded
        by the closed loop (see :func:`lstm_sequence_recorded`), so only the backward pass
        is computed.
        """
        cell = self.cell
        zeros = jnp.zeros(self.hidden_size, dtype=cell.weight_hh.dtype)
        if record is None:
            H = lstm_sequence(cell.weight_ih, cell.weight_hh, cell.bias, xs, zeros, zeros)
        else:
            H = lstm_sequence_recorded(
                cell.weight_ih, cell.weight_hh, cell.bias, xs, zeros, zeros, record["lstm_gates"], record["lstm_c"]
            )
        return H @ self.head.weight.T + self.head.bias

    def weight_mask(self) -> LSTMNet:
        """True on the weight matrices, False on the biases (MATLAB regularises weights only)."""
        mask = jax.tree.map(lambda _: False, self)
        return eqx.tree_at(lambda p: (p.cell.weight_ih, p.cell.weight_hh, p.head.weight), mask, (True, True, True))

    def warm_start(self, source: RecurrentNetwork) -> LSTMNet:
        W_ih = self._padded_input_weights(source)
        return eqx.tree_at(
            lambda n: (n.cell.weight_ih, n.cell.weight_hh, n.cell.bias, n.head.weight, n.head.bias),
            self,
            (W_ih, source.cell.weight_hh, source.cell.bias, source.head.weight, source.head.bias),
        )

    def with_input_weights(self, weight: Array) -> LSTMNet:
        if weight.shape != self.cell.weight_ih.shape:
            raise ConfigError(f"input weights must have shape {self.cell.weight_ih.shape}, got {weight.shape}")
        return eqx.tree_at(lambda n: n.cell.weight_ih, self, weight)

    def output_layer(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.head.weight), np.asarray(self.head.bias)


def to_torch_state_dict(net: LSTMNet) -> dict[str, np.ndarray]:
    """The weights in ``torch.nn.LSTM`` + ``torch.nn.Linear`` state-dict layout (NumPy arrays).

    Keys: ``lstm.weight_ih_l0`` (4h, in), ``lstm.weight_hh_l0`` (4h, h), ``lstm.bias_ih_l0``,
    ``lstm.bias_hh_l0`` (zeros; equinox keeps one bias), ``fc.weight`` (m, h), ``fc.bias``.
    Gate order i, f, g, o in both libraries.
    """
    cell = net.cell
    return {
        "lstm.weight_ih_l0": np.asarray(cell.weight_ih),
        "lstm.weight_hh_l0": np.asarray(cell.weight_hh),
        "lstm.bias_ih_l0": np.asarray(cell.bias),
        "lstm.bias_hh_l0": np.zeros_like(np.asarray(cell.bias)),
        "fc.weight": np.asarray(net.head.weight),
        "fc.bias": np.asarray(net.head.bias),
    }


def numpy_lstm_reference(sd: dict[str, np.ndarray], xs: np.ndarray) -> np.ndarray:
    """Direct NumPy implementation of the paper's eqs 22-28 on a state dict (for tests)."""
    W_ih, W_hh = sd["lstm.weight_ih_l0"], sd["lstm.weight_hh_l0"]
    b = sd["lstm.bias_ih_l0"] + sd["lstm.bias_hh_l0"]
    hs = W_hh.shape[1]
    W_i, W_f, W_g, W_o = (W_ih[k * hs : (k + 1) * hs] for k in range(4))
    R_i, R_f, R_g, R_o = (W_hh[k * hs : (k + 1) * hs] for k in range(4))
    b_i, b_f, b_g, b_o = (b[k * hs : (k + 1) * hs] for k in range(4))

    def sig(z: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-z))

    h = np.zeros(hs)
    c = np.zeros(hs)
    outs = []
    for x in xs:
        out_f = sig(W_f @ x + R_f @ h + b_f)  # (22)
        c_bar = np.tanh(W_g @ x + R_g @ h + b_g)  # (23)
        out_i = sig(W_i @ x + R_i @ h + b_i)  # (24)
        out_o = sig(W_o @ x + R_o @ h + b_o)  # (25)
        c = out_f * c + out_i * c_bar  # (26)
        h = out_o * np.tanh(c)  # (27)
        outs.append(sd["fc.weight"] @ h + sd["fc.bias"])  # (28)
    return np.array(outs)
