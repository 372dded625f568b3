"""A plain NumPy loop of the baseline + ANN closed loop.

It is the naive reference of the benchmarks (``lstmac speed`` reports the JAX
simulator's speed as a ratio to it) and an independent check of the simulator
in the tests.  Same model and step semantics as :mod:`lstmac.core.simulator`: RK4 with
the control law evaluated at every stage, the uncertainty segment fixed at the
step midpoint, an ideal actuator and a step command.  Runs may be batched on a
leading axis.
"""

from __future__ import annotations

import numpy as np

from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.uncertainty import ExpressionFunction, Uncertainty

__all__ = ["numpy_ann_rollout"]


def _sigmoid(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = 1.0 / (1.0 + np.exp(-z))
    return s, s * (1.0 - s)


def numpy_ann_rollout(
    design: ClosedLoopDesign,
    uncertainty: Uncertainty,
    V0: np.ndarray,
    *,
    n_steps: int,
    dt: float = 0.01,
    scales: np.ndarray | None = None,
    amplitude: float = 0.1,
    t_step: float = 1.0,
    F: float = 10.0,
    G: float = 10.0,
    use_ann: bool = True,
    lstm: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """Simulate ``n_steps`` steps; return ``e`` (B, n_steps+1, n) and the running min/max of e.

    Arguments:
        design: the baseline design.
        uncertainty: a schedule of :class:`ExpressionFunction` segments.
        V0: initial inner weights, (n_p+1, n_h) or batched (B, n_p+1, n_h).
        scales: per-run uncertainty scale (B,), default the uncertainty's scale.
        use_ann: False for the baseline alone.
        lstm: optional LSTM in the loop (one run only): the ``torch.nn.LSTM`` state dict of
            :func:`lstmac.controllers.lstm.to_torch_state_dict` plus ``e_min``, ``e_max``;
            sampled every step, zero-error offset over 1000 samples, k_lstm = 1.
    """
    V0 = np.asarray(V0, dtype=float)
    if V0.ndim == 2:
        V0 = V0[None]
    batch, _, n_h = V0.shape
    A, B, B_m, K, A_m = design.A, design.B, design.B_m, design.K, design.A_m
    PB = design.P @ B
    n_p, m = design.plant.n_p, design.plant.m
    n = A.shape[0]
    sc = np.full(batch, uncertainty.scale) if scales is None else np.asarray(scales, dtype=float)
    fns = [seg.fn for seg in uncertainty.segments]
    for fn in fns:
        if not isinstance(fn, ExpressionFunction):
            raise TypeError("the NumPy reference needs expression segments")
    starts = uncertainty.starts

    def deriv(x, xm, W, V, tau, fn, gain, t_mid):
        e = x - xm
        x_p = x[:, :n_p]
        r = np.where(t_mid >= t_step, amplitude, 0.0) * np.ones((batch, 1))  # step level fixed per step
        xb = np.concatenate([x_p, np.ones((batch, 1))], axis=1)
        z = np.einsum("bij,bi->bj", V, xb)
        sig, dsig = _sigmoid(z)
        sb = np.concatenate([sig, np.ones((batch, 1))], axis=1)
        f_hat = np.einsum("bij,bi->bj", W, sb)
        u = -(x @ K.T) - (f_hat if use_ann else 0.0) + u_lstm
        f = gain[:, None] * fn.numpy(x_p, tau)
        dx = x @ A.T + r @ B_m.T + (u + f) @ B.T
        dxm = xm @ A_m.T + r @ B_m.T
        ePB = e @ PB
        sp_z = np.concatenate([dsig * z, np.zeros((batch, 1))], axis=1)
        dW = F * np.einsum("bi,bj->bij", sb - sp_z, ePB)
        WtSp = np.einsum("bhm,bh->bmh", W[:, :-1, :], dsig)
        dV = G * np.einsum("bi,bh->bih", xb, np.einsum("bm,bmh->bh", ePB, WtSp))
        return dx, dxm, dW, dV

    x = np.zeros((batch, n))
    xm = np.zeros((batch, n))
    W = np.zeros((batch, n_h + 1, m))
    V = V0.copy()
    es = np.empty((batch, n_steps + 1, n))
    u_lstm = np.zeros((batch, m))
    if lstm is not None:
        W_ih, W_hh = lstm["lstm.weight_ih_l0"], lstm["lstm.weight_hh_l0"]
        b_l = lstm["lstm.bias_ih_l0"] + lstm["lstm.bias_hh_l0"]
        W_fc, b_fc = lstm["fc.weight"], lstm["fc.bias"]
        e_min, e_rng = lstm["e_min"], lstm["e_max"] - lstm["e_min"]
        hs = W_hh.shape[1]

        def cell(xin, h, c):
            z = W_ih @ xin + W_hh @ h + b_l
            i, f, g, o = (
                _sigmoid(z[:hs])[0],
                _sigmoid(z[hs : 2 * hs])[0],
                np.tanh(z[2 * hs : 3 * hs]),
                _sigmoid(z[3 * hs :])[0],
            )
            c = f * c + i * g
            h = o * np.tanh(c)
            return h, c

        x0 = -e_min / e_rng
        h0 = c0 = np.zeros(hs)
        offset = []
        for _ in range(1000):
            h0, c0 = cell(x0, h0, c0)
            offset.append(W_fc @ h0 + b_fc)
        h_l = c_l = np.zeros(hs)
    for k in range(n_steps + 1):
        t = k * dt
        es[:, k] = x - xm
        if lstm is not None:
            h_l, c_l = cell(((x - xm)[0] - e_min) / e_rng, h_l, c_l)
            u_lstm = (W_fc @ h_l + b_fc - offset[min(k, 999)])[None]
        seg = int(np.sum(t + 0.5 * dt >= starts[1:]))
        fn = fns[seg]
        gain = sc * uncertainty.segments[seg].gain
        y = (x, xm, W, V)
        tm = t + 0.5 * dt
        k1 = deriv(*y, t, fn, gain, tm)
        y2 = tuple(a + 0.5 * dt * b for a, b in zip(y, k1))
        k2 = deriv(*y2, t + 0.5 * dt, fn, gain, tm)
        y3 = tuple(a + 0.5 * dt * b for a, b in zip(y, k2))
        k3 = deriv(*y3, t + 0.5 * dt, fn, gain, tm)
        y4 = tuple(a + dt * b for a, b in zip(y, k3))
        k4 = deriv(*y4, t + dt, fn, gain, tm)
        x, xm, W, V = (a + dt / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4))
    return {"e": es, "e_min": es.min(axis=1), "e_max": es.max(axis=1)}
