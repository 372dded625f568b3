"""Stability tools: the constants and ultimate bounds of Theorem 1 (paper Appendix).

Given the closed-loop design and the user's known constants (Assumptions 1-2):

* ``eps_N``: bound on the NN approximation error on S_p;
* ``W_M``, ``V_M``: bounds on the ideal weights, ``Z_M = sqrt(W_M^2 + V_M^2)``;
* ``b_x``: radius of the compact set S_p on which the approximation holds;
* ``C_m``: bound on ``|x_m(t)|`` (computed from the reference model and the command);

the Appendix gives (Remark 7 and eq 54-60)

    C_0 = 2 C_sigma Z_M + eps_N,   C_1 = 2 C_sigma' C_m Z_M,   C_2 = 2 C_sigma' Z_M
    q_0 = |B^T P|_F (C_0 + u_bar_lstm),   q_1 = C_1 |B^T P|_F / kappa + Z_M
    |e| <= (kappa q_1^2 + 4 q_0) / (2 lambda_min(Q))
    |Z_tilde|_F <= q_1 / 2 + sqrt(q_1^2 / 4 + q_0 / kappa)

under the conditions ``k_z > C_2``, ``kappa > 0``, ``b_x > C_m`` and
``lambda_min(Q) > (kappa q_1^2 + 4 q_0) / (2 (b_x - C_m))``.

Two choices, documented in docs/stability.md:

* ``C_sigma`` bounds the hidden layer output including its bias entry,
  ``|[sigma; 1]| <= sqrt(n_h + 1)``; ``C_sigma'`` is the largest slope (1/4 sigmoid, 1 tanh).
* The paper's last condition reads ``b_x + C_m``; the proof needs the e-bound inside
  ``S_e = {|e| <= b_x - C_m}``, so the code uses ``b_x - C_m`` (and reports both).

The LSTM bound of Remark 8 is ``u_bar = |W_fc|_F sqrt(n_h) + |b_fc|``; with the
zero-error offset the compensator subtracts a second output of the same network,
so its bound is ``2 u_bar``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import optax
import scipy.linalg as sla

from lstmac._errors import ConfigError
from lstmac._jax import jax, jnp
from lstmac.config.schema import Config
from lstmac.controllers.ann import ACTIVATION_BOUNDS, ACTIVATIONS
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.result import SimulationResult

__all__ = [
    "StabilityConstants",
    "StabilityReport",
    "analyse",
    "reference_bound",
    "B747_CONSTANTS",
    "lyapunov_function",
    "fit_ideal_weights",
]


@dataclass(frozen=True)
class StabilityConstants:
    """The user's known constants (Assumptions 1-2).

    Defaults are the b747 values documented in docs/stability.md and measured by
    ``benchmarks/stability_constants.py``: an n_h = 4 network with ``|W|_F <= 5`` and
    ``|V|_F <= 25`` reproduces every f_train / f_test piece on the visited states to
    within ``eps_N = 0.02`` (fitted offline), and the states stay inside ``b_x = 1``.
    """

    eps_N: float = 0.02
    W_M: float = 5.0
    V_M: float = 25.0
    b_x: float = 1.0
    C_m: float | None = None

    @classmethod
    def from_config(cls, cfg: Config) -> StabilityConstants:
        """From a :class:`lstmac.config.Config`: W_M, V_M of the ANN, the rest from ``[stability]``."""
        return cls(
            eps_N=cfg.stability.eps_N,
            W_M=cfg.controller.ann.W_M,
            V_M=cfg.controller.ann.V_M,
            b_x=cfg.stability.b_x,
            C_m=cfg.stability.C_m,
        )

    def __post_init__(self) -> None:
        for name in ("eps_N", "W_M", "V_M", "b_x"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val >= 0):
                raise ConfigError(f"stability constant {name} must be a finite number >= 0, got {val!r}")
        if self.C_m is not None and not (math.isfinite(self.C_m) and self.C_m >= 0):
            raise ConfigError(f"C_m must be a finite number >= 0, got {self.C_m!r}")


B747_CONSTANTS = StabilityConstants()


def reference_bound(
    design: ClosedLoopDesign, amplitude: np.ndarray, *, horizon: float = 200.0, dt: float = 0.01
) -> dict[str, float]:
    """Bounds on |x_m(t)| for a command with |r_j| <= amplitude_j (Remark 4).

    Returns ``{"guaranteed": ..., "step": ...}``: the guaranteed bound
    ``int_0^inf |e^{A_m t} B_m| dt * |amplitude|`` (any command of that size), and the
    largest |x_m| reached by a step of that size (attained, so a lower bound).
    """
    A_m, B_m = design.A_m, design.B_m
    amp = np.asarray(amplitude, dtype=float)
    ts = np.arange(0.0, horizon + dt / 2, dt)
    Phi = sla.expm(A_m * dt)
    M = np.eye(A_m.shape[0])
    norms = np.empty(ts.size)
    for k in range(ts.size):
        norms[k] = np.linalg.norm(M @ B_m, 2)
        M = Phi @ M
    integral = float(np.trapezoid(norms, ts)) if hasattr(np, "trapezoid") else float(np.trapz(norms, ts))
    guaranteed = integral * float(np.linalg.norm(amp))
    x_ss = np.linalg.solve(-A_m, B_m @ amp)
    n = A_m.shape[0]
    Mb = np.zeros((n + 1, n + 1))
    Mb[:n, :n] = A_m
    Mb[:n, n] = B_m @ amp
    E = sla.expm(Mb * dt)
    x = np.zeros(n)
    peak = 0.0
    for _ in range(ts.size):
        x = E[:n, :n] @ x + E[:n, n]
        peak = max(peak, float(np.linalg.norm(x)))
    return {"guaranteed": guaranteed, "step": max(peak, float(np.linalg.norm(x_ss)))}


@dataclass
class StabilityReport:
    """Everything :func:`analyse` computes (see the module docstring)."""

    lambda_min_Q: float
    BtP_F: float
    C_sigma: float
    C_sigma_prime: float
    Z_M: float
    C_m: float
    C_m_step: float
    C0: float
    C1: float
    C2: float
    q0: float | None
    q1: float | None
    e_bound: float | None
    z_bound: float | None
    u_lstm_bound: float | None
    lambda_min_Q_required: float | None
    lambda_min_Q_required_paper: float | None
    assumptions_hold: bool
    violated: list[str] = field(default_factory=list)
    inputs: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def text(self) -> str:
        def f(x: Any) -> str:
            return "n/a" if x is None else (f"{x:.4g}" if isinstance(x, float) else str(x))

        lines = [
            "Theorem 1 (uniform ultimate boundedness) for this configuration",
            f"  lambda_min(Q) = {f(self.lambda_min_Q)}      |B^T P|_F = {f(self.BtP_F)}",
            f"  C_sigma = {f(self.C_sigma)}   C_sigma' = {f(self.C_sigma_prime)}   Z_M = {f(self.Z_M)}",
            f"  C_m = {f(self.C_m)} (guaranteed; a step of the command reaches {f(self.C_m_step)})",
            f"  C_0 = {f(self.C0)}   C_1 = {f(self.C1)}   C_2 = {f(self.C2)}",
            f"  q_0 = {f(self.q0)}   q_1 = {f(self.q1)}",
            f"  u_bar_lstm = {f(self.u_lstm_bound)}"
            + ("" if self.u_lstm_bound is not None else " (no model given: 0 used)"),
            f"  ultimate bound on |e|        : {f(self.e_bound)}",
            f"  ultimate bound on |Z_tilde|_F: {f(self.z_bound)}",
            f"  lambda_min(Q) needed         : {f(self.lambda_min_Q_required)} "
            f"(the paper's condition with b_x + C_m: {f(self.lambda_min_Q_required_paper)})",
        ]
        if self.assumptions_hold:
            lines.append("  All assumptions of Theorem 1 hold: the bounds above apply.")
        else:
            lines.append("  This configuration is OUTSIDE the theorem's assumptions; the bounds are not guaranteed:")
            lines += [f"    - {v}" for v in self.violated]
        return "\n".join(lines)


def analyse(
    design: ClosedLoopDesign,
    *,
    kappa: float,
    k_z: float,
    activation: str = "sigmoid",
    n_hidden: int = 4,
    constants: StabilityConstants = B747_CONSTANTS,
    amplitude: np.ndarray | None = None,
    u_lstm_bound: float | None = None,
) -> StabilityReport:
    """Compute the constants, bounds and conditions of Theorem 1.

    Arguments:
        design: the closed-loop design (P, Q, B).
        kappa, k_z: the ANN's e-modification and robustifying gains.
        activation, n_hidden: the ANN's hidden layer.
        constants: eps_N, W_M, V_M, b_x (and optionally C_m).
        amplitude: command size per output, for C_m (default 0.1 on each output).
        u_lstm_bound: bound on |u_lstm| (Remark 8) from a trained model, or None.
    """
    if activation not in ACTIVATION_BOUNDS:
        raise ConfigError(f"unknown activation {activation!r}")
    amp = np.full(design.plant.s, 0.1) if amplitude is None else np.asarray(amplitude, dtype=float)
    lam = float(np.linalg.eigvalsh(design.Q).min())
    BtP = float(np.linalg.norm(design.B.T @ design.P, "fro"))
    c_unit, c_sigma_p = ACTIVATION_BOUNDS[activation]
    C_sigma = c_unit * math.sqrt(n_hidden + 1)
    Z_M = math.hypot(constants.W_M, constants.V_M)
    bounds = reference_bound(design, amp)
    C_m = bounds["guaranteed"] if constants.C_m is None else float(constants.C_m)
    C0 = 2.0 * C_sigma * Z_M + constants.eps_N
    C1 = 2.0 * c_sigma_p * C_m * Z_M
    C2 = 2.0 * c_sigma_p * Z_M
    u_bar = 0.0 if u_lstm_bound is None else float(u_lstm_bound)
    violated = []
    q0 = BtP * (C0 + u_bar)
    q1 = e_bound = z_bound = need = need_paper = None
    if kappa > 0:
        q1 = C1 * BtP / kappa + Z_M
        e_bound = (kappa * q1 * q1 + 4.0 * q0) / (2.0 * lam)
        z_bound = q1 / 2.0 + math.sqrt(q1 * q1 / 4.0 + q0 / kappa)
        if constants.b_x > C_m:
            need = (kappa * q1 * q1 + 4.0 * q0) / (2.0 * (constants.b_x - C_m))
        need_paper = (kappa * q1 * q1 + 4.0 * q0) / (2.0 * (constants.b_x + C_m))
    else:
        violated.append(
            f"kappa = {kappa:g}: the theorem needs kappa > 0 (q_1 and the bound on Z_tilde divide by kappa)"
        )
    if not k_z > C2:
        violated.append(f"k_z = {k_z:g} is not > C_2 = {C2:.4g}: the robustifying term does not cancel the C_2 term")
    if not constants.b_x > C_m:
        violated.append(f"b_x = {constants.b_x:g} is not > C_m = {C_m:.4g}: S_e = {{|e| <= b_x - C_m}} is empty")
    elif need is not None and not lam > need:
        violated.append(
            f"lambda_min(Q) = {lam:.4g} is not > {need:.4g} = (kappa q_1^2 + 4 q_0) / (2 (b_x - C_m)): "
            "the ultimate bound on |e| is larger than the set where the NN approximation holds"
        )
    return StabilityReport(
        lambda_min_Q=lam,
        BtP_F=BtP,
        C_sigma=C_sigma,
        C_sigma_prime=c_sigma_p,
        Z_M=Z_M,
        C_m=C_m,
        C_m_step=bounds["step"],
        C0=C0,
        C1=C1,
        C2=C2,
        q0=q0,
        q1=q1,
        e_bound=e_bound,
        z_bound=z_bound,
        u_lstm_bound=u_lstm_bound,
        lambda_min_Q_required=need,
        lambda_min_Q_required_paper=need_paper,
        assumptions_hold=not violated,
        violated=violated,
        inputs={
            "kappa": kappa,
            "k_z": k_z,
            "activation": activation,
            "n_hidden": n_hidden,
            "eps_N": constants.eps_N,
            "W_M": constants.W_M,
            "V_M": constants.V_M,
            "b_x": constants.b_x,
            "command_amplitude": amp.tolist(),
        },
    )


# ----------------------------------------------------------- Lyapunov monitor
@functools.cache
def _fit_kernel(activation: str, steps: int) -> Any:
    """The jitted fit of :func:`fit_ideal_weights` (one per activation and step count; it
    compiles once per padded row count, not once per call)."""

    act = ACTIVATIONS[activation]
    opt = optax.adam(0.05)

    def outer(V: Any, X: Any, F: Any, w: Any, ridge: Any) -> tuple[Any, Any]:
        S = jnp.concatenate([act(X @ V)[0], jnp.ones((X.shape[0], 1))], axis=1)
        Sw = S * w[:, None]  # padding rows weigh 0
        n = jnp.sum(w)
        W = jnp.linalg.solve(S.T @ Sw + ridge * n * jnp.eye(S.shape[1]), Sw.T @ F)
        return W, S

    def loss(V: Any, X: Any, F: Any, w: Any, ridge: Any) -> Any:
        W, S = outer(V, X, F, w, ridge)
        return jnp.sum(w[:, None] * (S @ W - F) ** 2) / (jnp.sum(w) * F.shape[1])

    @jax.jit
    def run(V: Any, X: Any, F: Any, w: Any, ridge: Any) -> tuple[Any, Any, Any]:
        def body(carry: Any, _: Any) -> Any:
            V, st = carry
            g = jax.grad(loss)(V, X, F, w, ridge)
            up, st = opt.update(g, st, V)
            return (optax.apply_updates(V, up), st), None

        (V, _), _ = jax.lax.scan(body, (V, opt.init(V)), None, length=steps)
        W, _ = outer(V, X, F, w, ridge)
        return W, V, jnp.sqrt(loss(V, X, F, w, ridge))

    return run


def fit_ideal_weights(
    x_p: np.ndarray,
    f: np.ndarray,
    *,
    n_hidden: int,
    activation: str = "sigmoid",
    init_V: np.ndarray | None = None,
    steps: int = 400,
    seed: int = 0,
    ridge: float = 1e-4,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Stand-in ideal weights: fit ``W^T [sigma(V^T [x_p; 1]); 1]`` to f on visited states.

    V is optimised by Adam (optax); for each V the outer weights W are the ridge
    least-squares solution ``(S^T S + ridge N I)^-1 S^T f``.  The ridge picks, among the
    many weights that fit f on a small set of states equally well (the hidden outputs
    are nearly collinear there), ones of moderate norm.  The N samples are padded to the
    next power of two with rows of weight 0, so that segments of different lengths share
    one compiled fit.  Returns ``(W, V, rms_residual)``.
    """

    x_p, f = np.asarray(x_p, float), np.asarray(f, float)
    N = x_p.shape[0]
    if N < 1:
        raise ConfigError("fit_ideal_weights needs at least one sample")
    size = 1 << max(N - 1, 1).bit_length()
    X = np.zeros((size, x_p.shape[1] + 1))
    X[:N, :-1], X[:N, -1] = x_p, 1.0
    F = np.zeros((size,) + f.shape[1:])
    F[:N] = f
    w = np.zeros(size)
    w[:N] = 1.0
    n_in = X.shape[1]
    V0 = jnp.asarray(init_V) if init_V is not None else jax.random.uniform(jax.random.PRNGKey(seed), (n_in, n_hidden))
    W, V, resid = _fit_kernel(activation, int(steps))(V0, X, F, w, ridge)
    return np.asarray(W), np.asarray(V), float(resid)


def lyapunov_function(
    result: SimulationResult,
    *,
    F: float | np.ndarray = 10.0,
    G: float | np.ndarray = 10.0,
    n_hidden: int = 4,
    activation: str = "sigmoid",
    W_traj: np.ndarray | None = None,
    V_traj: np.ndarray | None = None,
    steps: int = 300,
) -> dict[str, Any]:
    """V(t) = e^T P e + tr(W~^T F^-1 W~) + tr(V~^T G^-1 V~) along a simulated trajectory.

    The ideal weights are unknown; the stand-in is, per uncertainty segment, the
    weights fitted offline to f on the states visited in that segment
    (:func:`fit_ideal_weights`), so V(t) jumps at the switches where the ideal
    weights change.  ``W_traj``/``V_traj`` are the ANN's weights along the run.

    Returns a dict with ``t``, ``V``, its three terms, and the fit residual per segment.
    """
    sig = result.signals
    P = result.design.P
    e = sig["e"]
    t = sig["t"]
    n_p = result.design.plant.n_p
    if W_traj is None or V_traj is None:
        raise ConfigError("lyapunov_function needs the ANN weight trajectories (W_traj, V_traj)")
    m = W_traj.shape[-1]
    Finv = np.linalg.inv(np.atleast_2d(F) * (np.eye(n_hidden + 1) if np.ndim(F) == 0 else 1.0))
    Ginv = np.linalg.inv(np.atleast_2d(G) * (np.eye(n_p + 1) if np.ndim(G) == 0 else 1.0))
    V_e = np.einsum("ti,ij,tj->t", e, P, e)
    V_w = np.zeros_like(t)
    V_v = np.zeros_like(t)
    fits = []
    seg_idx = sig["segment"]
    for i in np.unique(seg_idx):
        sel = seg_idx == i
        xs = sig["x"][sel, :n_p]
        fs = sig["f"][sel].reshape(-1, m)
        W_star, V_star, resid = fit_ideal_weights(
            xs, fs, n_hidden=n_hidden, activation=activation, init_V=V_traj[sel][-1], steps=steps
        )
        Wt = W_star[None] - W_traj[sel]
        Vt = V_star[None] - V_traj[sel]
        V_w[sel] = np.einsum("tij,ik,tkj->t", Wt, Finv, Wt)
        V_v[sel] = np.einsum("tij,ik,tkj->t", Vt, Ginv, Vt)
        fits.append(
            {
                "segment": int(i),
                "rms_residual": resid,
                "W_norm": float(np.linalg.norm(W_star)),
                "V_norm": float(np.linalg.norm(V_star)),
            }
        )
    return {"t": t, "V": V_e + V_w + V_v, "e_term": V_e, "W_term": V_w, "V_term": V_v, "fits": fits}
