"""Optimal input sequences with full knowledge, by sequential convex programming.

The problem (``clairvoyant``, and the peak certificate of ``mpc``): from a known state, with the
whole uncertainty schedule and command known, choose the input ``a_k`` applied over each step
(held; :func:`~lstmac.bounds._prediction.advance` is the loop's step) to minimise

* ``rms``: the mean of ``e_y,k^2`` over the samples ``k = 0..N``, or
* ``peak``: ``max_k |e_y,k|``, in its exact epigraph form (``min t`` subject to
  ``-t <= e_y,k <= t``, a linear program),

subject to the actuator's rate limit ``|a_k - a_(k-1)| <= R dt``, its magnitude limits, and the
commands already sent under a command delay.  Each iteration linearises the loop's step around
the current trajectory (``jax.jacfwd``, batched over the steps), solves the convex problem in
the sparse multiple-shooting form with cvxpy (Clarabel) inside a trust region, re-simulates the
new inputs with the nonlinear step, and keeps them only if the true objective fell (the trust
region grows after a success and shrinks after a failure).  It stops when an accepted step
lowers the objective by less than ``tol`` (relative) or after ``iterations``.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import numpy as np
import scipy.sparse as sp

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac.bounds._prediction import PerfectModel, advance, move_step
from lstmac.core.uncertainty import Uncertainty

__all__ = ["Schedule", "schedule_of", "optimal_inputs"]


class Schedule:
    """The uncertainty of each step: its function (an index into ``table``), gain and linear term."""

    def __init__(self, table: Sequence[Any], fn_ids: np.ndarray, gains: np.ndarray, K_lin: np.ndarray | None) -> None:
        self.table = tuple(table)
        self.fn_ids = np.asarray(fn_ids, dtype=int)
        self.gains = np.asarray(gains, dtype=float)
        self.K_lin = K_lin


def schedule_of(uncertainty: Uncertainty, n_steps: int, dt: float, k0: int = 0) -> Schedule:
    """The segments active over steps ``k0 .. k0 + n_steps - 1`` (chosen at each step's midpoint, as
    the loop chooses them)."""
    table: dict[Any, int] = {}
    ids = np.array([table.setdefault(seg.fn, len(table)) for seg in uncertainty.segments])
    mids = (k0 + np.arange(n_steps) + 0.5) * dt
    seg = np.searchsorted(uncertainty.starts[1:], mids, side="right")
    gains = uncertainty.scale * np.array([s.gain for s in uncertainty.segments])[seg]
    return Schedule(list(table), ids[seg], gains, uncertainty.linear)


def _cvxpy() -> Any:
    try:
        import cvxpy  # optional: the bounds' extra
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigError(
            "the clairvoyant reference and the mpc peak certificate need cvxpy: pip install 'lstmac[refs]'"
        ) from None
    return cvxpy


def optimal_inputs(
    model: PerfectModel,
    schedule: Schedule,
    y0: tuple,
    a_prev: Array,
    *,
    k0: int,
    n_steps: int,
    a_init: np.ndarray,
    fixed: Sequence[Any] = (),
    objective: str = "rms",
    iterations: int = 30,
    tol: float = 1e-7,
    trust: float = 0.05,
    feedback: Array | None = None,
    cancel: bool = False,
    v_init: np.ndarray | None = None,
    progress: Callable[[int, float], None] | None = None,
) -> tuple[np.ndarray, dict[str, Any]]:
    """The optimal inputs over ``n_steps`` steps from ``y0 = (x, x_m, surface)`` at step ``k0``.

    The variables are the moves ``d_k = a_k - a_(k-1)``, ``|d_k| <= R dt``, of the applied input; a
    move on its bound is sent as a command past it, so that the actuator also ramps inside the step
    (:func:`~lstmac.bounds._prediction.move_step`, the loop's own step).

    Arguments:
        model: the loop (matrices, actuator with its limits and lag, solver, command, dt).
        schedule: the uncertainty of each of the ``n_steps`` steps (:func:`schedule_of`).
        y0, a_prev: the state at the first step and the input applied before it.
        k0: the index of the first step (its time is ``k0 dt``).
        n_steps: steps to optimise (the objective reads the ``n_steps + 1`` states).
        a_init: a start that the limits allow: the applied inputs (n_steps, m), for example the
            canceller's.
        fixed: the commands already sent, which reach the actuator at the first steps (a command
            delay): they are applied as they are.
        objective: ``rms`` or ``peak``.
        iterations, tol, trust: the iteration cap, the relative stopping tolerance and the
            initial trust-region radius on the moves (in the input's unit).
        feedback: the baseline's gain K: the variables are then the inputs ``v_k`` added to the
            baseline's ``-K x`` (evaluated at every solver stage, as in the loop), the actuator
            applying its limits itself; for a plant that is unstable without its baseline, whose
            inputs replayed open loop amplify every difference.  ``v_init`` is the start.
        cancel: with ``feedback``, the law is the canceller's, ``-K x - f(x_p, t) + v_k`` (f the
            schedule's, evaluated at every solver stage): its family holds the canceller itself
            (``v = 0``), which no held command can match where the limits barely bind.
        progress: called with ``(iteration, objective)`` after each iteration.

    Returns:
        ``(commands, info)``: the command of each step (n_steps, m), the one that makes the loop apply
        the optimal input, and ``info`` with the objective's history, the solver times, the error
        sequence ``e_y`` of the ``n_steps + 1`` samples and the ``applied`` inputs (n_steps, m).
    """
    cp = _cvxpy()
    if objective not in ("rms", "peak"):
        raise ConfigError(f"objective must be 'rms' or 'peak', got {objective!r}")
    t_start = time.perf_counter()
    n_p, dt, act = model.n_p, model.dt, model.actuator
    m = int(np.size(a_prev))
    n = model.A.shape[0]
    lagged = bool(act.lag)
    ns = 2 * n + 2 * m  # [x; x_m; surface; a]
    C = np.asarray(model.C_p)[:, 0]
    e_row = np.zeros(ns)  # e_y = C^T (x_p - x_m,p) on the flat state
    e_row[:n_p] = C
    e_row[n : n + n_p] = -C
    prob_ = _StepProblem(
        model,
        jnp.asarray(schedule.fn_ids),
        jnp.asarray(schedule.gains),
        None if schedule.K_lin is None else jnp.asarray(schedule.K_lin),
        jnp.asarray(k0),
        None if feedback is None else jnp.asarray(feedback),
        tuple(schedule.table),
        m,
        n,
        lagged,
        bool(cancel),
    )
    if cancel and feedback is None:
        raise ConfigError("the canceller's law (cancel = True) is an offset over -K x: give feedback = K")
    if feedback is not None and len(fixed):
        raise ConfigError("the input optimisation over the baseline's feedback does not model a command delay")
    zeros_m = jnp.zeros(m)
    # the commands already sent are applied first, as the loop applies them
    fixed = np.asarray(fixed, dtype=float).reshape(-1, m)[:n_steps]
    n_fixed = fixed.shape[0]
    s = jnp.concatenate(
        [jnp.asarray(y0[0]), jnp.asarray(y0[1]), jnp.asarray(y0[2]) if lagged else zeros_m, jnp.asarray(a_prev)]
    )
    S_fixed = [np.asarray(s)]
    for j in range(n_fixed):
        s = _sent(prob_, s, jnp.asarray(fixed[j]), jnp.asarray(j))
        S_fixed.append(np.asarray(s))
    s0 = s
    n_free = n_steps - n_fixed
    ks = jnp.arange(n_fixed, n_steps)

    def rollout(d: Array) -> Array:
        return _rollout(prob_, s0, d, ks)

    def linearise(S: Array, d: Array) -> tuple[Array, Array]:
        return _linearise(prob_, S, d, ks)

    e_fixed = np.asarray(S_fixed[:-1]).reshape(-1, ns) @ e_row  # the samples before the free steps

    def errors(S: np.ndarray) -> np.ndarray:
        return np.concatenate([e_fixed, S @ e_row])

    def value(S: np.ndarray) -> float:
        e = errors(S)
        return float(np.mean(e * e)) if objective == "rms" else float(np.max(np.abs(e)))

    rate = np.asarray(getattr(act, "rate_max", np.full(m, np.inf)), dtype=float)
    u_min = np.asarray(getattr(act, "u_min", np.full(m, -np.inf)), dtype=float)
    u_max = np.asarray(getattr(act, "u_max", np.full(m, np.inf)), dtype=float)
    a_init = np.asarray(a_init, dtype=float).reshape(n_steps, m)[n_fixed:]
    a_start = np.asarray(s0)[2 * n + m :]
    if feedback is None:
        d_bar = np.diff(np.concatenate([a_start[None], a_init]), axis=0)
        d_bar = np.clip(d_bar, -rate * dt, rate * dt)
    else:  # the inputs over the baseline: no box, the actuator limits
        d_bar = np.asarray(v_init, dtype=float).reshape(n_steps, m)
        rate = np.full(m, np.inf)
        u_min, u_max = np.full(m, -np.inf), np.full(m, np.inf)
    S_bar = np.asarray(rollout(jnp.asarray(d_bar)))
    J = value(S_bar)
    if not np.isfinite(J):
        k_bad = int(np.argmax(~np.all(np.isfinite(S_bar), axis=1)))
        raise ConfigError(
            f"the start of the input optimisation diverges at t = {(k0 + n_fixed + k_bad) * dt:.2f} s: "
            "the starting inputs (the canceller's, held over each step) do not hold this loop; lower "
            "the uncertainty's scale or give another start"
        )
    history = [{"iteration": 0, "objective": J, "accepted": True}]
    solve_seconds = 0.0
    radius = float(trust)
    a_idx = np.arange(2 * n + m, ns)
    E = sp.kron(sp.eye(n_free + 1), sp.csr_matrix(e_row[None]), format="csr")
    P_a = sp.kron(sp.eye(n_free + 1), sp.csr_matrix((np.ones(m), (np.arange(m), a_idx)), shape=(m, ns)), format="csr")
    for it in range(1, iterations + 1 if n_free > 0 else 1):
        As, Bs = (np.asarray(v) for v in linearise(jnp.asarray(S_bar), jnp.asarray(d_bar)))
        A_blk, B_blk = _block_diag(As), _block_diag(Bs)
        S = cp.Variable((n_free + 1) * ns)
        d = cp.Variable(n_free * m)
        S_flat, d_flat = S_bar.ravel(), d_bar.ravel()
        cons = [
            S[:ns] == np.asarray(s0),
            S[ns:] == S_flat[ns:] + A_blk @ (S[:-ns] - S_flat[:-ns]) + B_blk @ (d - d_flat),
            cp.abs(d - d_flat) <= radius,
        ]
        if np.all(np.isfinite(rate)):
            cons.append(cp.abs(d) <= np.tile(rate * dt, n_free))
        a_all = P_a @ S
        if np.all(np.isfinite(u_max)):
            cons.append(a_all <= np.tile(u_max, n_free + 1))
        if np.all(np.isfinite(u_min)):
            cons.append(a_all >= np.tile(u_min, n_free + 1))
        scale = 1.0 / max(float(np.max(np.abs(errors(S_bar)))), 1e-12)
        err = scale * (E @ S)
        e_fix = scale * e_fixed
        if objective == "rms":
            prob = cp.Problem(cp.Minimize((cp.sum_squares(err) + float(e_fix @ e_fix)) / (n_steps + 1)), cons)
        else:
            t_peak = cp.Variable()
            prob = cp.Problem(
                cp.Minimize(t_peak),
                cons + [err <= t_peak, -err <= t_peak, t_peak >= float(np.max(np.abs(e_fix), initial=0.0))],
            )
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():  # an inaccurate solution is judged by the loop below
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=cp.CLARABEL)
        except cp.error.SolverError as exc:  # pragma: no cover - numerical trouble
            history.append({"iteration": it, "objective": J, "accepted": False, "status": f"solver: {exc}"})
            radius *= 0.25
            continue
        solve_seconds += time.perf_counter() - t0
        if d.value is None:
            history.append({"iteration": it, "objective": J, "accepted": False, "status": prob.status})
            radius *= 0.25
            continue
        d_new = np.clip(np.asarray(d.value).reshape(n_free, m), -rate * dt, rate * dt)
        if feedback is None:
            d_new = _within_magnitude(d_new, a_start, u_min, u_max)
        S_new = np.asarray(rollout(jnp.asarray(d_new)))
        J_new = value(S_new)
        accepted = J_new < J
        history.append(
            {"iteration": it, "objective": J_new, "accepted": bool(accepted), "radius": radius, "status": prob.status}
        )
        if progress is not None:
            progress(it, min(J, J_new))
        if accepted:
            gain = (J - J_new) / max(J, 1e-300)
            d_bar, S_bar, J = d_new, S_new, J_new
            radius *= 2.0
            if gain < tol:
                break
        else:
            radius *= 0.25
            if radius < 1e-12:
                break
    # the commands that make the loop apply these moves (a move on its bound: one R dt past it)
    a_seq = S_bar[:, a_idx]
    lo, hi = -rate * dt, rate * dt
    on_hi = d_bar >= hi - 1e-9 * np.where(np.isfinite(hi), hi, 1.0)
    on_lo = d_bar <= lo + 1e-9 * np.where(np.isfinite(hi), hi, 1.0)
    ext = np.where(on_hi, np.where(np.isfinite(hi), hi, 0.0), np.where(on_lo, np.where(np.isfinite(lo), lo, 0.0), 0.0))
    commands = np.concatenate([fixed, a_seq[:-1] + d_bar + ext]) if n_free else fixed
    if feedback is not None:
        commands = d_bar  # the inputs added to the baseline's
    applied = np.concatenate([np.asarray(S_fixed[1:]).reshape(-1, ns)[:, a_idx], S_bar[1:, a_idx]])
    info = {
        "objective": objective,
        "value": J,
        "history": history,
        "solver_seconds": solve_seconds,
        "seconds": time.perf_counter() - t_start,
        "e_y": errors(S_bar),
        "applied": applied,
    }
    return commands, info


class _StepProblem(eqx.Module):
    """The loop's step for the moves of one schedule (arrays as leaves, so that the compiled
    functions below serve every run of the same shape and functions)."""

    model: PerfectModel
    fn_ids: Array
    gains: Array
    K_lin: Array | None
    k0: Array
    K: Array | None
    table: tuple = eqx.field(static=True)
    m: int = eqx.field(static=True)
    n: int = eqx.field(static=True)
    lagged: bool = eqx.field(static=True)
    cancel: bool = eqx.field(static=True, default=False)

    def f_of(self, j: Array) -> Any:
        m = self.m

        def f(x_p: Array, tau: Array) -> Array:
            out = self.gains[j] * jax.lax.switch(
                self.fn_ids[j], [lambda xp, tt, fn=fn: jnp.reshape(fn(xp, tt), (m,)) for fn in self.table], x_p, tau
            )
            return out if self.K_lin is None else out + self.K_lin @ x_p

        return f

    def flat(self, y: tuple, a: Array) -> Array:
        return jnp.concatenate([y[0], y[1], y[2] if self.lagged else jnp.zeros(self.m), a])

    def unflat(self, s: Array) -> tuple[tuple, Array]:
        n, m = self.n, self.m
        return (s[:n], s[n : 2 * n], s[2 * n : 2 * n + m]), s[2 * n + m :]

    def step(self, s: Array, d: Array, j: Array) -> Array:
        y, a_prev = self.unflat(s)
        t = (self.k0 + j) * self.model.dt
        if self.K is not None:  # d: the input added to the baseline's -K x (and -f)
            f = self.f_of(j)

            def law(yc: tuple, tau: Array) -> Array:
                u = -(self.K @ yc[0]) + d
                return u - f(yc[0][: self.model.n_p], tau) if self.cancel else u

            a = self.model.actuator.sample(law(y, t), a_prev, self.model.dt)[0]
            return self.flat(advance(self.model, self.f_of(j), self.model.reference, y, law, a, t), a)
        y_new, a, _ = move_step(self.model, self.f_of(j), self.model.reference, y, a_prev, d, t)
        return self.flat(y_new, a)

    def sent(self, s: Array, u: Array, j: Array) -> Array:
        y, a_prev = self.unflat(s)
        act, dt = self.model.actuator, self.model.dt
        a = act.sample(u, a_prev, dt)[0]
        return self.flat(advance(self.model, self.f_of(j), self.model.reference, y, u, a, (self.k0 + j) * dt), a)


@eqx.filter_jit
def _rollout(prob: _StepProblem, s0: Array, d: Array, ks: Array) -> Array:
    def body(s: Array, inp: tuple) -> tuple:
        s_new = prob.step(s, inp[0], inp[1])
        return s_new, s_new

    _, S = jax.lax.scan(body, s0, (d, ks))
    return jnp.concatenate([s0[None], S])


@eqx.filter_jit
def _linearise(prob: _StepProblem, S: Array, d: Array, ks: Array) -> tuple[Array, Array]:
    return jax.vmap(jax.jacfwd(prob.step, argnums=(0, 1)))(S[:-1], d, ks)


@eqx.filter_jit
def _sent(prob: _StepProblem, s: Array, u: Array, j: Array) -> Array:
    return prob.sent(s, u, j)


def _block_diag(blocks: np.ndarray) -> sp.csr_matrix:
    """The block-diagonal CSR matrix of ``blocks`` (k, r, c): ``scipy.sparse.block_diag`` of the list,
    entry for entry (its explicit zeros kept, the same index arrays), built without its loop over the
    blocks (measured: 20x faster at 3000 blocks of 8 x 8)."""
    k, r, c = blocks.shape
    return sp.bsr_matrix((blocks, np.arange(k), np.arange(k + 1)), shape=(k * r, k * c)).tocsr()


def _within_magnitude(d: np.ndarray, a_start: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Moves whose running sum from ``a_start`` stays within the magnitude limits (the solver's
    tolerance may leave them by a hair)."""
    out = d.copy()
    a = a_start.copy()
    for k in range(out.shape[0]):
        nxt = np.clip(a + out[k], lo, hi)
        out[k] = nxt - a
        a = nxt
    return out
