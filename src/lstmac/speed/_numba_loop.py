"""Numba-compiled loops of the NumPy reference model: the practical floor of ``lstmac speed``.

The same model and step semantics as :func:`lstmac.speed._numpy_loop.numpy_ann_rollout`
(and so as :mod:`lstmac.core.simulator`): RK4 with the control law evaluated at every
stage, the uncertainty segment and the step command level fixed at the step midpoint,
an ideal actuator, the ANN update laws with a sigmoid hidden layer (W(0) = 0, V(0)
given, scalar F and G), optionally the LSTM compensator sampled once per step on the
normalised error with the zero-error offset over its first 1000 samples.  One run,
float64, ``fastmath`` off; the uncertainty is the ``paper-test`` schedule (eq 40,
:data:`lstmac.core.uncertainty.PAPER_TEST`) written out in :func:`_paper_test_f`, times the
schedule's scale and segment gains.

Numba is optional (the ``bench`` extra, ``pip install "lstmac[bench]"``): it is imported
on first use, and :func:`numba_available` says whether it can be.  The loops are plain
module functions compiled by :func:`kernels` (``numba.njit(cache=True)``, the NumPy error
model: no exception checks on division), so that the compiled functions resolve each other
as module globals.  ``tests/speed/test_numba_reference.py`` checks them against the NumPy
reference, the simulator and the preset's expressions.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.uncertainty import PAPER_TEST, Uncertainty, get_uncertainty

__all__ = [
    "numba_available",
    "kernels",
    "numba_ann_rollout",
    "matvec_stream_us",
    "PAPER_TEST_SOURCES",
    "OFFSET_SAMPLES",
]

#: the expressions that :func:`_paper_test_f` implements, segment by segment (must equal PAPER_TEST)
PAPER_TEST_SOURCES: tuple[str, ...] = (
    "0",
    "-0.1*exp(x1*x2)",
    "0.5*x2^2",
    "0.05*exp(x1 + 2*x2)",
    "-0.1*sin(0.05*x1*x2)",
    "0.1*(x1^2 + x2^3)",
    "-0.1*abs(cos(x2))",
    "-0.2*sin(x1*x2)",
    "0.1*(x1*x2)^2",
    "0.5*x2",
    "0.1*abs(x2)^x1",
    "-0.5*sin(x2)",
    "0.01*exp(x1)",
    "-0.4*x1^2",
    "0.2*x2^2",
)

#: samples of the zero-error LSTM response, then held (as in the NumPy reference)
OFFSET_SAMPLES = 1000


# ----------------------------------------------------------------- the kernels (plain Python until kernels())
def _paper_test_f(seg: int, x1: float, x2: float) -> float:
    """Segment ``seg`` of f_test (eq 40) at x1 = alpha, x2 = q (unscaled)."""
    if seg == 0:
        return 0.0
    if seg == 1:
        return -0.1 * math.exp(x1 * x2)
    if seg == 2:
        return 0.5 * x2**2
    if seg == 3:
        return 0.05 * math.exp(x1 + 2.0 * x2)
    if seg == 4:
        return -0.1 * math.sin(0.05 * x1 * x2)
    if seg == 5:
        return 0.1 * (x1**2 + x2**3)
    if seg == 6:
        return -0.1 * abs(math.cos(x2))
    if seg == 7:
        return -0.2 * math.sin(x1 * x2)
    if seg == 8:
        return 0.1 * (x1 * x2) ** 2
    if seg == 9:
        return 0.5 * x2
    if seg == 10:
        return 0.1 * abs(x2) ** x1
    if seg == 11:
        return -0.5 * math.sin(x2)
    if seg == 12:
        return 0.01 * math.exp(x1)
    if seg == 13:
        return -0.4 * x1**2
    return 0.2 * x2**2


def _segment(tm: float, starts: np.ndarray) -> int:
    """Index of the segment active at ``tm``: the number of later starts reached (the last stays on)."""
    seg = 0
    for s in range(1, starts.shape[0]):
        if tm >= starts[s]:
            seg += 1
    return seg


def _matvec_acc(WT, v, z):  # noqa: ANN001
    """z += W v, W given transposed (cols, rows) and C-contiguous.

    Axpy form (a row of W^T per entry of v, vectorised over the rows of W without
    reassociation), eight columns per pass over z so that z is loaded and stored once per
    eight columns: the same sums in the same order as one column at a time, bit for bit.
    """
    nj, ni = WT.shape
    nb = nj - nj % 8
    for j in range(0, nb, 8):
        v0, v1, v2, v3, v4, v5, v6, v7 = v[j], v[j + 1], v[j + 2], v[j + 3], v[j + 4], v[j + 5], v[j + 6], v[j + 7]
        w0, w1, w2, w3 = WT[j], WT[j + 1], WT[j + 2], WT[j + 3]
        w4, w5, w6, w7 = WT[j + 4], WT[j + 5], WT[j + 6], WT[j + 7]
        for i in range(ni):
            z[i] = (
                z[i]
                + w0[i] * v0
                + w1[i] * v1
                + w2[i] * v2
                + w3[i] * v3
                + w4[i] * v4
                + w5[i] * v5
                + w6[i] * v6
                + w7[i] * v7
            )
    for j in range(nb, nj):
        vj = v[j]
        for i in range(ni):
            z[i] += WT[j, i] * vj


def _lstm_cell(xin, h, c, WihT, WhhT, b, zl):  # noqa: ANN001
    """One LSTM step in place (gates i, f, g, o): z = W_ih x + W_hh h + b, c = f c + i g, h = o tanh(c)."""
    G4 = b.shape[0]
    hs = G4 // 4
    for i in range(G4):
        zl[i] = 0.0
    _matvec_acc(WihT, xin, zl)
    _matvec_acc(WhhT, h, zl)
    for i in range(hs):
        ig = 1.0 / (1.0 + math.exp(-(zl[i] + b[i])))
        fg = 1.0 / (1.0 + math.exp(-(zl[hs + i] + b[hs + i])))
        gg = math.tanh(zl[2 * hs + i] + b[2 * hs + i])
        og = 1.0 / (1.0 + math.exp(-(zl[3 * hs + i] + b[3 * hs + i])))
        ci = fg * c[i] + ig * gg
        c[i] = ci
        h[i] = og * math.tanh(ci)


def _head(h, W_fc, b_fc, out):  # noqa: ANN001
    for j in range(W_fc.shape[0]):
        acc = 0.0
        for i in range(W_fc.shape[1]):
            acc += W_fc[j, i] * h[i]
        out[j] = acc + b_fc[j]


def _closed_loop(
    A,
    B,
    Bm,
    K,
    Am,
    PB,
    V0,
    n_steps,
    dt,
    starts,
    gains,
    amplitude,
    t_step,
    F,
    G,  # noqa: ANN001
    use_ann,
    lstm_on,
    WihT,
    WhhT,
    b_l,
    W_fc,
    b_fc,
    e_min,
    e_rng,
    n_offset,
    es,
):
    """``n_steps + 1`` RK4 steps of the closed loop, e recorded before each into ``es`` (n_steps+1, n).

    The state is packed as y = [x (n), x_m (n), W ((n_h+1) x m), V ((n_p+1) x n_h)], row-major.
    The derivative is written once, inside the loop over the four RK4 stages: a call per
    stage with array arguments would cost more than the arithmetic (reference counts).
    With ``lstm_on`` the LSTM (k_lstm = 1) is sampled once per step on the normalised e, minus
    its zero-error response (the first ``n_offset`` samples, then held), computed here,
    inside the call, as in the NumPy reference.
    """
    n = A.shape[0]
    m = B.shape[1]
    n_p = V0.shape[0] - 1
    n_h = V0.shape[1]
    oW = 2 * n
    oV = oW + (n_h + 1) * m
    N = oV + (n_p + 1) * n_h
    y = np.zeros(N)
    for i in range(n_p + 1):
        for h in range(n_h):
            y[oV + i * n_h + h] = V0[i, h]
    kk = np.empty((4, N))
    ys = np.empty(N)
    z, sg, ds, ePB = np.empty(n_h), np.empty(n_h), np.empty(n_h), np.empty(m)
    u_lstm = np.zeros(m)
    h2 = 0.5 * dt
    c6 = dt / 6.0
    # the LSTM and its zero-error response
    hs = WhhT.shape[0]
    n_in = WihT.shape[0]
    zl = np.empty(4 * hs)
    xin = np.empty(n_in)
    out = np.empty(m)
    h_l = np.zeros(hs)
    c_l = np.zeros(hs)
    offset = np.zeros((max(n_offset, 1), m))
    if lstm_on:
        for i in range(n_in):
            xin[i] = -e_min[i] / e_rng[i]
        for k in range(n_offset):
            _lstm_cell(xin, h_l, c_l, WihT, WhhT, b_l, zl)
            _head(h_l, W_fc, b_fc, out)
            for j in range(m):
                offset[k, j] = out[j]
        h_l[:] = 0.0
        c_l[:] = 0.0
    for k in range(n_steps + 1):
        t = k * dt
        for i in range(n):
            es[k, i] = y[i] - y[n + i]
        if lstm_on:
            for i in range(n_in):
                xin[i] = (es[k, i] - e_min[i]) / e_rng[i]
            _lstm_cell(xin, h_l, c_l, WihT, WhhT, b_l, zl)
            _head(h_l, W_fc, b_fc, out)
            ko = min(k, n_offset - 1)
            for j in range(m):
                u_lstm[j] = out[j] - offset[ko, j]
        tm = t + 0.5 * dt
        seg = _segment(tm, starts)
        gain = gains[seg]
        r = amplitude if tm >= t_step else 0.0
        for st in range(4):
            # the stage's state
            if st == 0:
                for i in range(N):
                    ys[i] = y[i]
            elif st < 3:
                for i in range(N):
                    ys[i] = y[i] + h2 * kk[st - 1, i]
            else:
                for i in range(N):
                    ys[i] = y[i] + dt * kk[2, i]
            # hidden layer: z = V^T [x_p; 1], sigma(z) and its derivative
            for h in range(n_h):
                acc = 0.0
                for i in range(n_p):
                    acc += ys[i] * ys[oV + i * n_h + h]
                acc += ys[oV + n_p * n_h + h]
                z[h] = acc
                s = 1.0 / (1.0 + math.exp(-acc))
                sg[h] = s
                ds[h] = s * (1.0 - s)
            # e^T P B
            for j in range(m):
                acc = 0.0
                for i in range(n):
                    acc += (ys[i] - ys[n + i]) * PB[i, j]
                ePB[j] = acc
            # plant and reference model without the input term
            for i in range(n):
                acc = 0.0
                accm = 0.0
                for q in range(n):
                    acc += A[i, q] * ys[q]
                    accm += Am[i, q] * ys[n + q]
                kk[st, i] = acc + Bm[i, 0] * r
                kk[st, n + i] = accm + Bm[i, 0] * r
            # u = -K x - f_hat + u_lstm, plus the matched uncertainty (m = 1)
            fval = gain * _paper_test_f(seg, ys[0], ys[1])
            for j in range(m):
                acc = 0.0
                for q in range(n):
                    acc += K[j, q] * ys[q]
                u = -acc
                if use_ann:
                    fh = 0.0
                    for h in range(n_h):
                        fh += ys[oW + h * m + j] * sg[h]
                    fh += ys[oW + n_h * m + j]
                    u = u - fh
                u = u + u_lstm[j]
                if j == 0:
                    u = u + fval
                for i in range(n):
                    kk[st, i] += B[i, j] * u
            # W' = F (sb - S' z) e^T P B
            for h in range(n_h):
                a = sg[h] - ds[h] * z[h]
                for j in range(m):
                    kk[st, oW + h * m + j] = F * (a * ePB[j])
            for j in range(m):
                kk[st, oW + n_h * m + j] = F * ePB[j]
            # V' = G [x_p; 1] (e^T P B W^T S')
            for h in range(n_h):
                s = 0.0
                for j in range(m):
                    s += ePB[j] * (ys[oW + h * m + j] * ds[h])
                for i in range(n_p):
                    kk[st, oV + i * n_h + h] = G * (ys[i] * s)
                kk[st, oV + n_p * n_h + h] = G * s
        for i in range(N):
            y[i] = y[i] + c6 * (kk[0, i] + 2.0 * kk[1, i] + 2.0 * kk[2, i] + kk[3, i])


def _ann_loop(
    A,
    B,
    Bm,
    K,
    Am,
    PB,
    V0,
    n_steps,
    dt,
    starts,
    gains,
    amplitude,
    t_step,
    F,
    G,  # noqa: ANN001
    use_ann,
    es,
):
    """(a) The baseline + ANN loop."""
    e2 = np.empty((0, 0))
    e1 = np.empty(0)
    _closed_loop(
        A,
        B,
        Bm,
        K,
        Am,
        PB,
        V0,
        n_steps,
        dt,
        starts,
        gains,
        amplitude,
        t_step,
        F,
        G,
        use_ann,
        False,
        e2,
        e2,
        e1,
        e2,
        e1,
        e1,
        e1,
        0,
        es,
    )


def _ann_lstm_loop(
    A,
    B,
    Bm,
    K,
    Am,
    PB,
    V0,
    n_steps,
    dt,
    starts,
    gains,
    amplitude,
    t_step,
    F,
    G,  # noqa: ANN001
    WihT,
    WhhT,
    b_l,
    W_fc,
    b_fc,
    e_min,
    e_rng,
    n_offset,
    es,
):
    """(b) The baseline + ANN + LSTM loop (k_lstm = 1, zero-error offset over ``n_offset`` samples)."""
    _closed_loop(
        A,
        B,
        Bm,
        K,
        Am,
        PB,
        V0,
        n_steps,
        dt,
        starts,
        gains,
        amplitude,
        t_step,
        F,
        G,
        True,
        True,
        WihT,
        WhhT,
        b_l,
        W_fc,
        b_fc,
        e_min,
        e_rng,
        n_offset,
        es,
    )


def _matvec_repeat(WT, v, z, reps):  # noqa: ANN001
    """z += W v, ``reps`` times: the recurrent product of the LSTM step alone (the weight stream)."""
    for _ in range(reps):
        _matvec_acc(WT, v, z)


# in dependency order: a kernel's callees are compiled (replaced by dispatchers) before it
_KERNELS = (
    "_paper_test_f",
    "_segment",
    "_matvec_acc",
    "_lstm_cell",
    "_head",
    "_closed_loop",
    "_ann_loop",
    "_ann_lstm_loop",
    "_matvec_repeat",
)
_COMPILED: SimpleNamespace | None = None


def numba_available() -> bool:
    """Whether numba can be imported (the ``bench`` extra)."""
    try:
        import numba  # noqa: F401, PLC0415
    except ImportError:
        return False
    return True


def kernels() -> SimpleNamespace:
    """The njit-compiled kernels (numba imported here; ImportError without it).

    Attributes ``paper_test_f(seg, x1, x2)``, ``ann_loop``, ``ann_lstm_loop``, ``matvec_repeat``
    (each compiled on its first call for the argument types, cached on disk).
    """
    global _COMPILED
    if _COMPILED is None:
        import numba  # noqa: PLC0415

        g = globals()
        for name in _KERNELS:
            if not isinstance(g[name], numba.core.registry.CPUDispatcher):
                g[name] = numba.njit(cache=True, fastmath=False, error_model="numpy")(g[name])
        _COMPILED = SimpleNamespace(
            paper_test_f=g["_paper_test_f"],
            segment=g["_segment"],
            ann_loop=g["_ann_loop"],
            ann_lstm_loop=g["_ann_lstm_loop"],
            matvec_repeat=g["_matvec_repeat"],
        )
    return _COMPILED


# ----------------------------------------------------------------- the Python entry points
def _check_paper_test(unc: Uncertainty) -> None:
    labels = tuple(seg.label for seg in unc.segments)
    starts = tuple(float(seg.start) for seg in unc.segments)
    if labels != tuple(p[2] for p in PAPER_TEST) or starts != tuple(float(p[0]) for p in PAPER_TEST):
        raise ValueError(f"the compiled reference implements the paper-test schedule only, got {unc!r}")
    if unc.linear is not None:
        raise ValueError("the compiled reference has no matched linear term (K_u)")


def numba_ann_rollout(
    design: ClosedLoopDesign,
    V0: np.ndarray,
    *,
    n_steps: int,
    dt: float = 0.01,
    uncertainty: Uncertainty | None = None,
    amplitude: float = 0.1,
    t_step: float = 1.0,
    F: float = 10.0,
    G: float = 10.0,
    use_ann: bool = True,
    lstm: dict[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """One run of ``n_steps`` steps of the compiled loop; ``e`` (n_steps+1, n) and its min/max.

    Arguments as :func:`lstmac.speed._numpy_loop.numpy_ann_rollout` (one run: ``V0`` is
    (n_p+1, n_h)); ``uncertainty`` must be the ``paper-test`` schedule (any scale and
    segment gains; default scale 1).  ``lstm``: the torch-layout state dict plus
    ``e_min``, ``e_max`` (``use_ann`` is then True, as in the NumPy reference's branch).
    """
    k = kernels()
    unc = get_uncertainty("paper-test") if uncertainty is None else uncertainty
    _check_paper_test(unc)
    if design.B.shape[1] != 1 or design.B_m.shape[1] != 1:
        raise ValueError("the compiled reference needs one input and one command (m = 1)")
    V0 = np.ascontiguousarray(np.asarray(V0, dtype=float))
    if V0.ndim != 2 or V0.shape[0] != design.plant.n_p + 1:
        raise ValueError(f"V0 must be (n_p+1, n_h), got shape {V0.shape}")
    mats = tuple(
        np.ascontiguousarray(np.asarray(a, dtype=float))
        for a in (design.A, design.B, design.B_m, design.K, design.A_m, design.P @ design.B)
    )
    starts = np.ascontiguousarray(unc.starts, dtype=float)
    gains = np.array([unc.scale * seg.gain for seg in unc.segments], dtype=float)
    es = np.empty((int(n_steps) + 1, design.A.shape[0]))
    common = (*mats, V0, int(n_steps), float(dt), starts, gains, float(amplitude), float(t_step), float(F), float(G))
    if lstm is None:
        k.ann_loop(*common, bool(use_ann), es)
    else:
        W_ih = np.asarray(lstm["lstm.weight_ih_l0"], dtype=float)
        W_hh = np.asarray(lstm["lstm.weight_hh_l0"], dtype=float)
        b_l = np.ascontiguousarray(
            np.asarray(lstm["lstm.bias_ih_l0"], dtype=float) + np.asarray(lstm["lstm.bias_hh_l0"], dtype=float)
        )
        W_fc = np.ascontiguousarray(np.asarray(lstm["fc.weight"], dtype=float))
        b_fc = np.ascontiguousarray(np.asarray(lstm["fc.bias"], dtype=float))
        e_min = np.ascontiguousarray(np.asarray(lstm["e_min"], dtype=float))
        e_rng = np.ascontiguousarray(np.asarray(lstm["e_max"], dtype=float) - e_min)
        k.ann_lstm_loop(
            *common,
            np.ascontiguousarray(W_ih.T),
            np.ascontiguousarray(W_hh.T),
            b_l,
            W_fc,
            b_fc,
            e_min,
            e_rng,
            OFFSET_SAMPLES,
            es,
        )
    return {"e": es, "e_min": es.min(axis=0), "e_max": es.max(axis=0)}


def matvec_stream_us(W: np.ndarray, *, reps: int = 2000, repeats: int = 5) -> dict[str, Any]:
    """Time of one product ``W @ h`` with W in cache (µs): the compiled axpy loop and NumPy's BLAS.

    Returns ``{"numba_us", "numpy_us"}`` (``numba_us`` None without numba), each the best of
    ``repeats`` timings of ``reps`` products, divided by ``reps``.
    """
    W = np.ascontiguousarray(np.asarray(W, dtype=float))
    h = np.random.default_rng(0).uniform(-1.0, 1.0, W.shape[1])
    out: dict[str, Any] = {"numba_us": None}
    best = math.inf
    z = np.empty(W.shape[0])
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(reps):
            np.dot(W, h, out=z)
        best = min(best, time.perf_counter() - t0)
    out["numpy_us"] = best / reps * 1e6
    if numba_available():
        k = kernels()
        WT = np.ascontiguousarray(W.T)
        z = np.zeros(W.shape[0])
        k.matvec_repeat(WT, h, z, 1)  # compile
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            k.matvec_repeat(WT, h, z, reps)
            best = min(best, time.perf_counter() - t0)
        out["numba_us"] = best / reps * 1e6
    return out
