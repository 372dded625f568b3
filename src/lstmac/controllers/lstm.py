"""LSTM compensator (paper eqs 21-30, SPEC section 1).

A single-layer LSTM (gates i, f, g, o as in ``torch.nn.LSTM``; equinox's
``LSTMCell``) followed by a linear layer to the m inputs:

    out_f = sigma(W_f e_n + R_f h + b_f)          (22)
    c_bar = tanh (W_g e_n + R_g h + b_g)          (23)
    out_i = sigma(W_i e_n + R_i h + b_i)          (24)
    out_o = sigma(W_o e_n + R_o h + b_o)          (25)
    c     = out_f * c + out_i * c_bar             (26)
    h     = out_o * tanh(c)                       (27)
    u     = W_fc h + b_fc                         (28)

Input: the min-max normalised error ``(e - e_min) / (e_max - e_min)`` (eq 33), plus
the rate-saturation flag ``u_r`` in {+0.1, -0.1, 0} (eqs 41-42) in the rate-informed
variant.  The network runs every ``T`` seconds (``period`` steps) and its output is
held in between (eqs 21, 22).  The control contribution is ``k_lstm * u``; the
recorded signal ``u_lstm`` is that contribution.

``zero_offset=True`` (the default training recipe, see docs/training.md) subtracts
the output the network gives for the constant input that corresponds to ``e = 0``
(computed once per parameter set, over ``offset_samples`` samples and then held):
``u_lstm = 0`` whenever the error has stayed zero, so the LSTM can give neither a
start-up kick nor a constant offset for the ANN's bias to absorb.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import numpy as np

from .._errors import ConfigError
from .._jax import Array, jax, jnp
from ._base import Component, Context

__all__ = ["LSTMNet", "LSTMCompensator", "RATE_FLAG_SCALE", "to_torch_state_dict", "numpy_lstm_reference"]

RATE_FLAG_SCALE = 0.1  # u_r = +-0.1 when the rate saturates (paper eq 41)


def _glorot(key: Array, shape: tuple[int, int]) -> Array:
    fan_out, fan_in = shape
    lim = math.sqrt(6.0 / (fan_in + fan_out))
    return jax.random.uniform(key, shape, minval=-lim, maxval=lim, dtype=jnp.float64)


def _lstm_forward(W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array) -> tuple:
    hs = W_hh.shape[1]
    proj = xs @ W_ih.T + b  # the input projection of all samples at once

    def body(carry: tuple[Array, Array], p: Array) -> tuple:
        h, c = carry
        lin = p + W_hh @ h
        i = jax.nn.sigmoid(lin[:hs])
        f = jax.nn.sigmoid(lin[hs:2 * hs])
        g = jnp.tanh(lin[2 * hs:3 * hs])
        o = jax.nn.sigmoid(lin[3 * hs:])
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
    return H, (W_ih, W_hh, xs, h0, c0, H, C, G, TC)


def _lstm_sequence_bwd(res: tuple, dH: Array) -> tuple:
    W_ih, W_hh, xs, h0, c0, H, C, G, TC = res
    hs = W_hh.shape[1]
    C_prev = jnp.concatenate([c0[None], C[:-1]])

    def body(carry: tuple[Array, Array], inp: tuple) -> tuple:
        dh_next, dc_next = carry
        dh_t, gates, c_prev, tc = inp
        i, f, g, o = gates[:hs], gates[hs:2 * hs], gates[2 * hs:3 * hs], gates[3 * hs:]
        dh = dh_t + dh_next
        dc = dc_next + dh * o * (1.0 - tc * tc)
        dlin = jnp.concatenate([dc * g * i * (1.0 - i), dc * c_prev * f * (1.0 - f),
                                dc * i * (1.0 - g * g), dh * tc * o * (1.0 - o)])
        return (dlin @ W_hh, dc * f), dlin

    (dh0, dc0), DL = jax.lax.scan(body, (jnp.zeros(hs), jnp.zeros(hs)), (dH, G, C_prev, TC), reverse=True)
    H_prev = jnp.concatenate([h0[None], H[:-1]])
    return DL.T @ xs, DL.T @ H_prev, DL.sum(0), DL @ W_ih, dh0, dc0


lstm_sequence.defvjp(_lstm_sequence_fwd, _lstm_sequence_bwd)


@jax.custom_vjp
def lstm_sequence_recorded(W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array, G: Array,
                           C: Array) -> Array:
    """:func:`lstm_sequence` when its forward pass is already known.

    ``G`` (N, 4h, the activated gates i, f, g, o) and ``C`` (N, h, the cell states)
    must be the forward pass of these weights on ``xs``, as recorded by the closed
    loop (:class:`LSTMCompensator` with ``record_internal``); the hidden states are
    rebuilt from them and the backward pass is the same BPTT.  Training uses it to
    skip a second forward pass over the episode.
    """
    hs = W_hh.shape[1]
    return G[:, 3 * hs:] * jnp.tanh(C)


def _recorded_fwd(W_ih: Array, W_hh: Array, b: Array, xs: Array, h0: Array, c0: Array, G: Array, C: Array) -> tuple:
    hs = W_hh.shape[1]
    TC = jnp.tanh(C)
    H = G[:, 3 * hs:] * TC
    return H, (W_ih, W_hh, xs, h0, c0, H, C, G, TC)


def _recorded_bwd(res: tuple, dH: Array) -> tuple:
    grads = _lstm_sequence_bwd(res, dH)
    G, C = res[7], res[6]
    return (*grads, jnp.zeros_like(G), jnp.zeros_like(C))


lstm_sequence_recorded.defvjp(_recorded_fwd, _recorded_bwd)


class LSTMNet(eqx.Module):
    """The trainable network: one LSTM layer and a linear output layer.

    Arguments:
        input_size: 3 for b747 (the error components), 4 with the rate flag.
        hidden_size: hidden units (default 128, paper).
        output_size: m.
        key: PRNG key.  Weights are Glorot-uniform (the paper's Xavier); the gate
            biases are zero except the forget gate's, which is 1 (MATLAB's
            ``unit-forget-gate`` default); the output bias is zero.
    """

    cell: eqx.nn.LSTMCell
    head: eqx.nn.Linear

    def __init__(self, input_size: int, hidden_size: int = 128, output_size: int = 1, *, key: Array) -> None:
        if input_size < 1 or hidden_size < 1 or output_size < 1:
            raise ConfigError("LSTM sizes must be >= 1")
        k1, k2, k3, k4 = jax.random.split(key, 4)
        cell = eqx.nn.LSTMCell(input_size, hidden_size, key=k1)
        h = hidden_size
        bias = jnp.zeros(4 * h).at[h:2 * h].set(1.0)
        cell = eqx.tree_at(lambda c: (c.weight_ih, c.weight_hh, c.bias), cell,
                           (_glorot(k2, (4 * h, input_size)), _glorot(k3, (4 * h, h)), bias))
        head = eqx.nn.Linear(hidden_size, output_size, key=k4)
        head = eqx.tree_at(lambda l: (l.weight, l.bias), head,
                           (_glorot(k4, (output_size, hidden_size)), jnp.zeros(output_size)))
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

    def step(self, x: Array, state: tuple[Array, Array]) -> tuple[Array, tuple[Array, Array]]:
        """One sample: returns ``(u, (h, c))``."""
        h, c = self.cell(x, state)
        return self.head(h), (h, c)

    def sequence(self, xs: Array, record: tuple[Array, Array] | None = None) -> Array:
        """Outputs for an input sequence (N, input_size), starting from zero state.

        ``record = (gates, cells)``: the forward pass recorded by the closed loop
        (see :func:`lstm_sequence_recorded`), so only the backward pass is computed.
        """
        cell = self.cell
        zeros = jnp.zeros(self.hidden_size)
        if record is None:
            H = lstm_sequence(cell.weight_ih, cell.weight_hh, cell.bias, xs, zeros, zeros)
        else:
            H = lstm_sequence_recorded(cell.weight_ih, cell.weight_hh, cell.bias, xs, zeros, zeros, *record)
        return H @ self.head.weight.T + self.head.bias

    def step_gates(self, x: Array | None, state: tuple[Array, Array], proj: Array | None = None,
                   ) -> tuple[Array, tuple[Array, Array], Array]:
        """One sample, also returning the activated gates [i, f, g, o] (4h,).

        ``proj``: the input projection ``weight_ih @ x + bias`` (4h,) when the caller
        has it already (then ``x`` is ignored).
        """
        h, c = state
        cell = self.cell
        hs = self.hidden_size
        if proj is None:
            proj = cell.weight_ih @ x + cell.bias
        lin = cell.weight_hh @ h + proj
        i = jax.nn.sigmoid(lin[:hs])
        f = jax.nn.sigmoid(lin[hs:2 * hs])
        g = jnp.tanh(lin[2 * hs:3 * hs])
        o = jax.nn.sigmoid(lin[3 * hs:])
        c = f * c + i * g
        h = o * jnp.tanh(c)
        return self.head(h), (h, c), jnp.concatenate([i, f, g, o])

    def output_bound(self) -> float:
        """Remark 8: ``|u| <= |W_fc|_F sqrt(n_h) + |b_fc|``."""
        W = np.asarray(self.head.weight)
        b = np.asarray(self.head.bias)
        return float(np.linalg.norm(W) * math.sqrt(self.hidden_size) + np.linalg.norm(b))


class LSTMCompensator(Component):
    """The LSTM in the loop: normalisation, sampling period, hold, gain and zero offset.

    Arguments:
        net: the network.
        e_min, e_max: per-component normalisation constants (n,), from
            :func:`lstmac.training.normalisation_constants`.
        k_lstm: gain on the output (default 1; ramped from 0 during training).
        period: sampling period T in steps of dt (default 1: T = dt).
        rate_input: feed the rate-saturation flag as an extra input.
        zero_offset: subtract the output for the constant zero-error input.
    """

    net: LSTMNet
    e_min: Array
    e_range: Array
    k_lstm: Array
    offset: Array | None
    proj0: Array | None
    w_delta: Array | None
    period: int = eqx.field(static=True)
    offset_samples: int = eqx.field(static=True)
    rate_input: bool = eqx.field(static=True)
    zero_offset: bool = eqx.field(static=True)
    record_internal: bool = eqx.field(static=True)

    def __init__(self, net: LSTMNet, e_min: Any, e_max: Any, *, k_lstm: float = 1.0, period: int = 1,
                 rate_input: bool = False, zero_offset: bool = True, offset_samples: int = 1000,
                 record_internal: bool = False) -> None:
        e_min = np.asarray(e_min, dtype=float)
        e_max = np.asarray(e_max, dtype=float)
        if e_min.shape != e_max.shape or e_min.ndim != 1:
            raise ConfigError(f"normalisation constants must be vectors of equal length, got {e_min.shape}, {e_max.shape}")
        rng = e_max - e_min
        if not np.all(np.isfinite(rng)) or np.any(rng <= 0):
            bad = [i for i, v in enumerate(rng) if not (np.isfinite(v) and v > 0)]
            raise ConfigError(f"normalisation range e_max - e_min is zero or invalid for error component(s) {bad}")
        expected = e_min.shape[0] + (1 if rate_input else 0)
        if net.input_size != expected:
            raise ConfigError(f"the LSTM has {net.input_size} inputs but needs {expected} "
                              f"({e_min.shape[0]} error components{' + rate flag' if rate_input else ''})")
        if int(period) < 1:
            raise ConfigError(f"the LSTM period must be >= 1 step, got {period}")
        self.net = net
        self.e_min = jnp.asarray(e_min)
        self.e_range = jnp.asarray(rng)
        self.k_lstm = jnp.asarray(float(k_lstm))
        self.period = int(period)
        self.rate_input = bool(rate_input)
        self.zero_offset = bool(zero_offset)
        self.offset = None
        self.proj0 = None
        self.w_delta = None
        if int(offset_samples) < 2:
            raise ConfigError(f"offset_samples must be >= 2, got {offset_samples}")
        self.offset_samples = int(offset_samples)
        self.record_internal = bool(record_internal)

    @property
    def signals(self) -> tuple[str, ...]:  # type: ignore[override]
        """``u_lstm``; with ``record_internal`` also the gates and cell state of each sample (training)."""
        return ("u_lstm", "lstm_gates", "lstm_c") if self.record_internal else ("u_lstm",)

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        hs = self.net.hidden_size
        return {"u_lstm": (m,), "lstm_gates": (4 * hs,), "lstm_c": (hs,)}[name]

    # ----------------------------------------------------------- inputs
    def inputs(self, e: Array, rate_flag: Array | None = None) -> Array:
        """Network input for errors ``e`` (..., n) and rate flags (..., m) (eq 33, 42)."""
        x = (e - self.e_min) / self.e_range
        if self.rate_input:
            flag = jnp.zeros(x.shape[:-1] + (1,)) if rate_flag is None else rate_flag[..., :1]
            x = jnp.concatenate([x, RATE_FLAG_SCALE * flag], axis=-1)
        return x

    def zero_input(self) -> Array:
        """The input for ``e = 0`` and no saturation."""
        return self.inputs(jnp.zeros_like(self.e_min))

    # -------------------------------------------------------- component
    def init(self, key: Array) -> tuple[None, tuple]:
        hs = self.net.hidden_size
        zeros = jnp.zeros(hs)
        state = (zeros, zeros, jnp.zeros(self.net.output_size))
        return None, (*state, jnp.zeros(4 * hs)) if self.record_internal else state

    def prepare(self, n_steps: int) -> LSTMCompensator:
        """Precompute what does not depend on the loop.

        The input projection is split as ``W_ih x + b = proj0 + w_delta^T d`` with
        ``proj0 = W_ih x(e=0) + b`` and ``d = [e, u_r]`` the raw error and rate flag
        (the normalisation scales are folded into ``w_delta``, one row per input).
        Inside the scan, ``w_delta^T d`` is then a sum of a few scaled contiguous rows
        that XLA:CPU fuses with the recurrent product's output: about 0.5 us per step
        cheaper than a second matrix-vector kernel (``lstmac bench --only
        rollout_lstm``).  While ``d = 0`` the projection is exactly ``proj0``, so the
        zero-error response below is the loop's own arithmetic and ``u_lstm`` is
        exactly 0 while ``e`` is exactly 0.
        """
        cell = self.net.cell
        scale = 1.0 / self.e_range
        if self.rate_input:
            scale = jnp.concatenate([scale, jnp.full(cell.input_size - scale.shape[0], RATE_FLAG_SCALE)])
        proj0 = cell.weight_ih @ self.zero_input() + cell.bias
        w_delta = cell.weight_ih.T * scale[:, None]
        prepared = eqx.tree_at(lambda c: (c.proj0, c.w_delta), self, (proj0, w_delta),
                               is_leaf=lambda x: x is None)
        if not self.zero_offset:
            return prepared

        def body(state: tuple[Array, Array], _: Any) -> tuple:
            u, state, _ = self.net.step_gates(None, state, proj0)
            return state, u

        zeros = jnp.zeros(self.net.hidden_size)
        _, offset = jax.lax.scan(body, (zeros, zeros), None, length=self.offset_samples)
        return eqx.tree_at(lambda c: c.offset, prepared, offset, is_leaf=lambda x: x is None)

    def _projection(self, e: Array, rate_flag: Array) -> Array:
        """``W_ih x + b`` for the network input of ``e`` and the rate flag, from the prepared split."""
        if self.proj0 is None or self.w_delta is None:
            raise RuntimeError("LSTMCompensator.prepare(n_steps) must run before a rollout")
        d = jnp.concatenate([e, rate_flag[:1]]) if self.rate_input else e
        if d.shape[0] > 8:
            return self.proj0 + d @ self.w_delta
        proj = self.proj0
        for j in range(d.shape[0]):
            proj = proj + d[j] * self.w_delta[j]
        return proj

    def zero_response(self, params: LSTMNet) -> Array:
        """The network's outputs for the zero-error input over ``offset_samples`` samples.

        The offset subtracted at sample n is ``zero_response[min(n, offset_samples - 1)]``:
        the response settles to a fixed point within a few hundred samples, and holding
        its value after ``offset_samples`` keeps the loss and the loop identical and cheap.
        """
        x0 = jnp.broadcast_to(self.zero_input(), (self.offset_samples, params.input_size))
        return params.sequence(x0)

    def offset_settled(self) -> float:
        """Change of the zero-error response over its last sample (0 when fully settled)."""
        z = np.asarray(self.zero_response(self.net))
        return float(np.max(np.abs(z[-1] - z[-2])))

    def sample(self, cont: None, disc: tuple, ctx: Context) -> tuple:
        h, c, held = disc[:3]

        def update(_: Any) -> tuple:
            u, (hn, cn), gates = self.net.step_gates(None, (h, c), self._projection(ctx.e, ctx.rate_flag))
            if self.zero_offset:
                if self.offset is None:
                    raise RuntimeError("LSTMCompensator.prepare(n_steps) must run before a rollout")
                n = jnp.minimum(ctx.step // self.period, self.offset.shape[0] - 1)
                u = u - self.offset[n]
            return (hn, cn, u, gates) if self.record_internal else (hn, cn, u)

        if self.period == 1:
            return update(None)
        return jax.lax.cond(ctx.step % self.period == 0, update, lambda _: disc, None)

    def evaluate(self, cont: None, disc: tuple, ctx: Context) -> tuple[dict[str, Array], None]:
        out = {"u_lstm": self.k_lstm * disc[2]}
        if self.record_internal:
            out["lstm_gates"] = disc[3]
            out["lstm_c"] = disc[1]
        return out, None

    def offline_outputs(self, params: LSTMNet, e: Array, rate_flag: Array | None = None,
                        record: tuple[Array, Array] | None = None) -> Array:
        """The held outputs for a recorded sequence of samples (N, n): what the loop applied / k_lstm.

        ``record``: the loop's recorded gates and cells for these samples (skips the forward pass).
        """
        x = self.inputs(e, rate_flag)
        out = params.sequence(x, record)
        if self.zero_offset:
            z = self.zero_response(params)
            idx = jnp.minimum(jnp.arange(x.shape[0]), self.offset_samples - 1)
            out = out - z[idx]
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "kind": "lstm",
            "hidden_size": self.net.hidden_size,
            "input_size": self.net.input_size,
            "period_steps": self.period,
            "rate_input": self.rate_input,
            "zero_offset": self.zero_offset,
            "offset_samples": self.offset_samples,
            "k_lstm": float(self.k_lstm),
            "e_min": np.asarray(self.e_min).tolist(),
            "e_max": (np.asarray(self.e_min) + np.asarray(self.e_range)).tolist(),
        }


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
    W_i, W_f, W_g, W_o = (W_ih[k * hs:(k + 1) * hs] for k in range(4))
    R_i, R_f, R_g, R_o = (W_hh[k * hs:(k + 1) * hs] for k in range(4))
    b_i, b_f, b_g, b_o = (b[k * hs:(k + 1) * hs] for k in range(4))

    def sig(z: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + np.exp(-z))

    h = np.zeros(hs)
    c = np.zeros(hs)
    outs = []
    for x in xs:
        out_f = sig(W_f @ x + R_f @ h + b_f)          # (22)
        c_bar = np.tanh(W_g @ x + R_g @ h + b_g)      # (23)
        out_i = sig(W_i @ x + R_i @ h + b_i)          # (24)
        out_o = sig(W_o @ x + R_o @ h + b_o)          # (25)
        c = out_f * c + out_i * c_bar                 # (26)
        h = out_o * np.tanh(c)                        # (27)
        outs.append(sd["fc.weight"] @ h + sd["fc.bias"])  # (28)
    return np.array(outs)
