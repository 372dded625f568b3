"""The perfect model of the loop's step that the ``mpc`` reference predicts with.

It is the loop's step (docs/method.md section 1; its dynamics are :func:`lstmac.core.loop.dynamics`,
the one statement of them) for a command held over the step: the actuator's
limiter at the step start and inside the step (:meth:`~lstmac.Actuator.sample` and
:meth:`~lstmac.Actuator.stage`), its lag, the plant with the uncertainty function ``f`` of the
active segment, the reference model, integrated by the loop's own solver.  Its input is
parametrised by the *move* ``d`` relative to the input applied at the previous step start,
``u_k = a_(k-1) + d`` with ``|d| <= R dt`` (the box of :func:`move_bounds`, in which the limiter
at the step start never binds, so the prediction is smooth in the moves); a move on its bound
is sent as a command one more ``R dt`` beyond it (:func:`command_of`), so that the actuator also
ramps inside the step, as it does for any command past the rate limit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import equinox as eqx
import numpy as np

from lstmac._jax import Array, jax, jnp
from lstmac.core.component import LoopModel
from lstmac.core.loop import Matrices, dynamics

__all__ = [
    "PerfectModel",
    "PredictionState",
    "advance",
    "move_step",
    "magnitude",
    "predict",
    "predict_policy",
    "move_bounds",
    "command_of",
    "blocks",
]


class PerfectModel(eqx.Module):
    """The loop's matrices, actuator, solver and step, as arrays a jitted prediction can carry."""

    A: Array
    B: Array
    B_m: Array
    A_m: Array
    C_p: Array
    actuator: Any
    solver: Any
    reference: Any
    n_p: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    sensors_delay: int = eqx.field(static=True, default=0)  # steps of the command delay
    held: bool = eqx.field(static=True, default=False)  # the loop samples its controllers once per step

    @classmethod
    def of(cls, loop: LoopModel) -> PerfectModel:
        d = loop.design
        return cls(
            jnp.asarray(d.A),
            jnp.asarray(d.B),
            jnp.asarray(d.B_m),
            jnp.asarray(d.A_m),
            jnp.asarray(d.plant.C_p),
            loop.actuator,
            loop.solver,
            loop.reference,
            d.plant.n_p,
            float(loop.dt),
            0 if loop.sensors is None else loop.sensors.command_delay(loop.dt),
            loop.sampling == "step",
        )


def advance(
    model: PerfectModel,
    f: Callable[[Array, Array], Array],
    r_of: Callable[[Array, Array], Array],
    y: tuple,
    u: Array | Callable[[tuple, Array], Array],
    a: Array,
    t: Array,
) -> tuple:
    """One step of the loop from ``y = (x, x_m, surface)`` at ``t``: the command ``u`` held over the
    step (or ``u(y_stage, tau)``, a law evaluated at every solver stage, as the loop evaluates a
    controller), ``a`` the limiter's output at the step start; inside the step the plant sees
    ``actuator.stage(u, a, h)`` (through the lag, if any), and the command is ``r_of(tau, t_mid)``."""
    mats = Matrices(model.A, model.B, model.B_m, model.A_m, None, None)
    n_p, dt, act = model.n_p, model.dt, model.actuator
    lag = float(act.lag)
    t_mid = t + 0.5 * dt

    def derivative(y: tuple, a_c: Array, tau: Array) -> tuple:
        x, xm, surf = y
        # the loop's own dynamics (lstmac.core.loop.dynamics), with the truth swapped for the assumed f
        dx, dxm = dynamics(mats, x, xm, a_c if not lag else surf, f(x[:n_p], tau), r_of(tau, t_mid), fused=False)
        dsurf = (a_c - surf) / lag if lag else jnp.zeros_like(surf)
        return dx, dxm, dsurf

    k1 = derivative(y, a, t)

    def stage(yc: tuple, c: float) -> tuple:
        uc = u(yc, t + c * dt) if callable(u) else u
        return derivative(yc, act.stage(uc, a, c * dt), t + c * dt)

    return model.solver.advance(stage, y, k1, dt)


class PredictionState(NamedTuple):
    """The loop's state at a step start, as the model needs it."""

    x: Array  # augmented state [x_p; x_e] (n,)
    x_m: Array  # reference-model state (n,)
    surface: Array  # lagged surface (m,) (unused without a lag)
    a_prev: Array  # the limiter's output at the previous step start (m,)


def move_bounds(model: PerfectModel, m: int) -> tuple[Array, Array]:
    """The box of the moves: ``+-R dt`` per input (``+-inf`` without a rate limit)."""
    rate = getattr(model.actuator, "rate_max", None)
    bound = jnp.full(m, jnp.inf) if rate is None else jnp.asarray(rate) * model.dt
    return -bound, bound


def command_of(model: PerfectModel, a_prev: Array, move: Array) -> Array:
    """The command of a move: ``a_prev + d``, and one more ``R dt`` past a move on its bound (the
    input then keeps ramping inside the step); no gradient flows through that extension."""
    lo, hi = move_bounds(model, move.shape[-1])
    tol = 1e-9 * jnp.where(jnp.isfinite(hi), hi, 1.0)
    extra = jnp.where(move >= hi - tol, hi, jnp.where(move <= lo + tol, lo, 0.0))
    extra = jnp.where(jnp.isfinite(extra), extra, 0.0)
    return a_prev + move + jax.lax.stop_gradient(extra)


def magnitude(act: Any, a: Array) -> Array:
    """``a`` within the actuator's magnitude limits (unchanged without them)."""
    lo, hi = getattr(act, "u_min", None), getattr(act, "u_max", None)
    return a if lo is None else jnp.clip(a, lo, hi)


def move_step(
    model: PerfectModel,
    f: Callable[[Array, Array], Array],
    r_of: Callable[[Array, Array], Array],
    y: tuple,
    a_prev: Array,
    move: Array,
    t: Array,
) -> tuple[tuple, Array, Array]:
    """One step of a move ``|d| <= R dt``: the applied input ``a = a_prev + d`` (within the magnitude
    limits), the command :func:`command_of` (so a move on its bound ramps on inside the step), and the
    loop's step.  Inside the box the rate clip of the actuator never binds, so ``a`` is written without
    it, which keeps the derivative in the move where the move sits on its bound.

    Returns:
        ``(y_new, a, u)``.
    """
    u = command_of(model, a_prev, move)
    a = magnitude(model.actuator, a_prev + move)
    return advance(model, f, r_of, y, u, a, t), a, u


def predict(
    model: PerfectModel,
    f: Callable[[Array, Array], Array],
    state: PredictionState,
    t0: Array,
    r: Array,
    moves: Array,
    pending: Array | None,
) -> tuple[Array, Array, Array]:
    """Predict the loop over ``len(moves)`` steps from ``state`` at ``t0``.

    Arguments:
        model: the loop (design, actuator, solver, dt).
        f: the uncertainty function assumed to persist, ``f(x_p, t)``.
        state: the state at ``t0``.
        t0: the time of the first step.
        r: the command, held over the horizon (m,).
        moves: the move of each step's command (H, m) (the first ``d`` steps of a command delay
            ignore theirs: ``pending`` gives their commands).
        pending: the absolute commands of the first ``d`` steps (d, m), or None.

    Returns:
        ``(x, x_m, u, end)``: the augmented and reference-model states after each step (H, n), the
        command of each step (H, m), and the state after the last step.
    """
    dt, act = model.dt, model.actuator
    n_pending = 0 if pending is None else pending.shape[0]

    def step(carry: tuple, j: Array) -> tuple:
        y, a_prev = carry
        t = t0 + j * dt
        r_of = lambda tau, t_mid: r  # noqa: E731 - the command held over the horizon
        y_new, a, u = move_step(model, f, r_of, y, a_prev, moves[j], t)
        if n_pending:  # a command already sent: the actuator takes it as it is
            u_p = pending[jnp.minimum(j, n_pending - 1)]
            a_p = act.sample(u_p, a_prev, dt)[0]
            y_p = advance(model, f, r_of, y, u_p, a_p, t)
            late = j < n_pending
            y_new = jax.tree.map(lambda p, q: jnp.where(late, p, q), y_p, y_new)
            a, u = jnp.where(late, a_p, a), jnp.where(late, u_p, u)
        return (y_new, a), (y_new[0], y_new[1], u)

    y0 = (state.x, state.x_m, state.surface)
    (y_end, a_end), (xs, xms, us) = jax.lax.scan(step, (y0, state.a_prev), jnp.arange(moves.shape[0]))
    return xs, xms, us, PredictionState(y_end[0], y_end[1], y_end[2], a_end)


def predict_policy(
    model: PerfectModel,
    K: Array,
    f: Callable[[Array, Array], Array],
    state: PredictionState,
    t0: Array,
    r: Array,
    offsets: Array,
    pending: Array | None,
) -> tuple[Array, Array, Array]:
    """Predict the loop under the canceller's law plus an offset held over each step,
    ``u = -K x - f(x_p, t) + delta_j``, over ``len(offsets)`` steps from ``state`` at ``t0``.

    Without a command delay the law is evaluated at every solver stage, as the loop evaluates the
    canceller (held over each step from its start where the loop samples once per step); under a delay of ``d`` steps the first ``d`` steps apply ``pending`` (the commands
    already sent) and each later command is the law at its step's start, held (a delayed command is
    computed when it is sent, from the state predicted for its arrival).

    Returns:
        ``(x, x_m, u, end, a)``: the states after each step (H, n), each step's command at its start
        (H, m), the state after the last step, and the input applied at each step's start (H, m).
    """
    dt, act, n_p = model.dt, model.actuator, model.n_p
    n_pending = 0 if pending is None else pending.shape[0]
    r_of = lambda tau, t_mid: r  # noqa: E731 - the command held over the horizon

    def law(x: Array, tau: Array, delta: Array) -> Array:
        return -(K @ x) - f(x[:n_p], tau) + delta

    def step(carry: tuple, j: Array) -> tuple:
        y, a_prev = carry
        t = t0 + j * dt
        delta = offsets[j]
        u0 = law(y[0], t, delta)
        if n_pending or model.held:
            if n_pending:
                u_p = pending[jnp.minimum(j, n_pending - 1)]
                u0 = jnp.where(j < n_pending, u_p, u0)
            a, _, _ = act.sample(u0, a_prev, dt)
            y_new = advance(model, f, r_of, y, u0, a, t)  # held: sent earlier, or delayed
        else:
            a, _, _ = act.sample(u0, a_prev, dt)
            y_new = advance(model, f, r_of, y, lambda yc, tau: law(yc[0], tau, delta), a, t)
        return (y_new, a), (y_new[0], y_new[1], u0, a)

    y0 = (state.x, state.x_m, state.surface)
    (y_end, a_end), (xs, xms, us, a_s) = jax.lax.scan(step, (y0, state.a_prev), jnp.arange(offsets.shape[0]))
    return xs, xms, us, PredictionState(y_end[0], y_end[1], y_end[2], a_end), a_s


def blocks(n_steps: int, n_moves: int) -> np.ndarray:
    """Move blocking: the block of each of ``n_steps`` steps for ``n_moves`` free moves, short
    blocks first (quadratic spacing: the first moves are single steps)."""
    n_moves = min(n_moves, n_steps)
    edges = [0]
    for i in range(1, n_moves + 1):
        edges.append(max(edges[-1] + 1, int(round(n_steps * (i / n_moves) ** 2))))
    edges[-1] = n_steps
    idx = np.zeros(n_steps, dtype=int)
    for b in range(n_moves):
        idx[edges[b] : edges[b + 1]] = b
    return idx
