"""The closed loop's step and its scan: the one statement of the loop's dynamics.

Closed loop (docs/method.md, paper eqs 1-13):

    x' = A x + B_m r + B (u + f),    x_m' = A_m x_m + B_m r,    e = x - x_m
    u_cmd = u_bl + (sum of every CONTROL signal of the components),   u_bl = -K x   (eq 13)
    f_hat = (sum of every ESTIMATE signal)

and the actuator maps the commanded u to the applied u.  :func:`scan_loop` is the loop over
fixed steps as one ``lax.scan``; :mod:`lstmac.core.simulator` builds it, batches it and runs it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import equinox as eqx

from lstmac._jax import Array, jax, jnp
from lstmac.core.actuator import Actuator
from lstmac.core.component import Component, Context, Truth
from lstmac.core.reference import Reference
from lstmac.core.sensors import Sensors
from lstmac.core.signals import LOOP_SIGNALS, Role
from lstmac.core.solvers import Solver

PyTree = Any

#: when the controllers compute their command: at every solver stage, or once per step (sampled data)
SAMPLINGS = ("stage", "step")


class ClosedLoop(eqx.Module):
    """The fixed part of a rollout: matrices, components, actuator, command, uncertainty table."""

    A: Array
    B: Array
    B_m: Array
    A_m: Array
    K: Array
    components: tuple[Component, ...]
    actuator: Actuator
    reference: Reference
    sensors: Sensors | None
    table: tuple[Any, ...] = eqx.field(static=True)
    n_p: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    has_linear: bool = eqx.field(static=True, default=False)


class Runs(NamedTuple):
    """The per-run inputs of a rollout function (:meth:`Simulator.rollout_fn`).

    In a batch, the fields that differ between runs carry a leading run axis.  Change a
    field with ``runs._replace(scale=..., init=...)``; ``init`` holds, per component, the
    ``(continuous, discrete)`` initial states (``component.init(key)``).
    """

    starts: Array  # (S,) segment start times (padded with +inf)
    fn_ids: Array  # (S,) index into the function table
    gains: Array  # (S,) per-segment gain
    scale: Array  # () global scale
    K_lin: Array  # (m, n_p) matched linear term (Remark 1)
    x_p0: Array  # (n_p,) initial plant state
    u0: Array  # (m,) actuator position before t = 0
    init: tuple  # per component (continuous, discrete) initial states
    sensor_key: Array | None = None  # PRNG key of the sensor noise (noisy sensors only)

    def take(self, i: Any) -> Runs:
        """Run ``i`` of a batch whose every field has a leading run axis (the runs of
        ``rollout_fn(..., one_run=True)``); ``i`` may be traced, so one compiled loop serves them all."""
        return Runs(*(None if f is None else jax.tree.map(lambda a: a[i], f) for f in self))


def signal_roles(components: Sequence[Component]) -> dict[str, Role]:
    """Every component signal with its role, in component order."""
    out: dict[str, Role] = {}
    for comp in components:
        out.update(comp.signal_roles())
    return out


class OdeState(eqx.Module):
    """What the solver integrates over a step."""

    x: Array  # the augmented state [x_p; x_I] (the true plant)
    x_m: Array  # the reference model
    conts: tuple  # the components' continuous states
    surface: Array | None = None  # the lagged actuator position (with a first-order lag)


class DelayLines(eqx.Module):
    """The real setting's memory: the sensor noise and the transport delays' ring buffers."""

    noise: Array | None = None  # the band-limited sensor noise of this step
    xbuf: Array | None = None  # (d, n_p) the plant states of the last d steps (measurement delay)
    ubuf: Array | None = None  # (d, m) the commands of the last d steps (command delay)


class LoopState(eqx.Module):
    """The loop's state at a step start (the carry of the scan)."""

    ode: OdeState
    discs: tuple  # the components' discrete states
    a_prev: Array  # the limiter's output at the previous step start
    rate_flag: Array  # the rate-saturation sign of the previous step
    mag_flag: Array  # the magnitude-saturation sign of the previous step
    diverged_at: Array  # the first step whose state is not finite (-1: none)
    extrema: dict  # name -> (running min, running max)
    delays: DelayLines
    u_cmd_prev: Array  # the command computed at the previous step start


class Evaluation(NamedTuple):
    """The loop's signals at one instant (stage 1 of a step, or a solver stage)."""

    x_true: Array
    x: Array  # what the controllers measure
    x_m: Array
    e: Array
    r: Array
    u_bl: Array
    u_cmd: Array
    f: Array
    f_hat: Array
    signals: dict
    dconts: tuple  # the components' continuous derivatives


class Matrices(NamedTuple):
    """The plant's and the reference model's matrices, as the dynamics read them (:func:`matrices`)."""

    A: Array
    B: Array
    B_m: Array
    A_m: Array
    ABBm: Array  # [A, B, B_m]
    AmBm: Array  # [A_m, B_m]


def matrices(A: Array, B: Array, B_m: Array, A_m: Array) -> Matrices:
    """The matrices of :func:`dynamics`, with the fused blocks computed once."""
    return Matrices(A, B, B_m, A_m, jnp.concatenate([A, B, B_m], axis=1), jnp.concatenate([A_m, B_m], axis=1))


def dynamics(mats: Matrices, x: Array, x_m: Array, u: Array, f: Array, r: Array, *, fused: bool) -> tuple[Array, Array]:
    """The loop's dynamics: ``x' = A x + B (u + f) + B_m r`` and ``x_m' = A_m x_m + B_m r`` (docs/method.md
    section 1), ``u`` the input the plant sees.  The closed loop and the bounds' prediction both call it.

    Arguments:
        fused: one product with ``[A, B, B_m]`` (fewer XLA:CPU kernels; one run) instead of three
            (they vectorise better over a batch axis); the same numbers up to rounding.
    """
    if fused:
        return mats.ABBm @ jnp.concatenate([x, u + f, r]), mats.AmBm @ jnp.concatenate([x_m, r])
    Bmr = mats.B_m @ r
    return mats.A @ x + mats.B @ (u + f) + Bmr, mats.A_m @ x_m + Bmr


def scan_loop(
    loop: ClosedLoop,
    run: Runs,
    n_steps: int,
    dt: float,
    solver: Solver,
    record: tuple[str, ...] | None,
    extrema: tuple[str, ...],
    batched: bool = False,
    gradients: tuple = (),
    sampling: str = "stage",
) -> tuple[Array, dict[str, Array], Array]:
    """The closed loop over ``n_steps`` steps as one ``lax.scan``: the packed rows of the recorded
    signals, the extrema, and the first step whose state is not finite (-1: none)."""
    n_p, m = loop.n_p, loop.m
    s = loop.B_m.shape[1]
    comps = tuple(comp.prepare(n_steps) for comp in loop.components)
    roles = tuple(tuple(comp.signal_roles().items()) for comp in comps)
    x0 = jnp.concatenate([run.x_p0, jnp.zeros(s)])
    conts0 = tuple(st[0] for st in run.init)
    discs0 = tuple(st[1] for st in run.init)
    zeros_m = jnp.zeros(m)
    # the bounds told of each switch late (oracle-measured, mpc-measured): one delay (Simulator checks it)
    late = max((comp.late_truth for comp in comps), default=0)
    sampled = sampling == "step"
    # The "real" setting (all static: without sensors or lag the step is unchanged).
    sens = loop.sensors
    noisy = sens is not None and sens.noisy
    d_meas = 0 if sens is None else sens.measurement_delay(dt)
    d_cmd = 0 if sens is None else sens.command_delay(dt)
    measured = noisy or d_meas > 0
    lag = float(loop.actuator.lag)
    # the integrator rows of A: x_I' = r - C_p^T x_p integrates the measured output
    A_int = loop.A[:, :n_p].at[:n_p].set(0.0) if measured else None
    mats = matrices(loop.A, loop.B, loop.B_m, loop.A_m)

    def measure(x: Array, meas: tuple) -> Array:
        """What the controllers see: [x_p + noise (or the delayed sample); x_I]."""
        if not measured:
            return x
        noise, held = meas
        x_p = x[:n_p] if held is None else held
        if noise is not None:
            x_p = x_p + noise
        return jnp.concatenate([x_p, x[n_p:]])

    def evaluate(
        y: OdeState,
        discs: tuple,
        tau: Array,
        t_mid: Array,
        k: Array,
        a_prev: Array,
        flags: tuple[Array, Array],
        fn: Any,
        gain: Array,
        meas: tuple,
        late_seg: Any = None,
    ) -> Evaluation:
        x_true, x_m, conts = y.x, y.x_m, y.conts
        x = measure(x_true, meas)
        e = x - x_m
        x_p = x[:n_p]
        r = loop.reference(tau, t_mid)
        f = true_f(fn, gain, x_true, tau)
        # the segment active `late` steps ago, evaluated here (the bounds told of a switch late)
        f_late = (
            None
            if late_seg is None
            else active_f(loop, run, late_seg[0], late_seg[1])(lambda fl, _: fl(x_true[:n_p], tau), None)
        )
        u_bl = -(loop.K @ x)
        ctx = Context(tau, x, x_m, e, x_p, r, k, u_bl, a_prev, flags[0], flags[1], f, None, None, f_late)
        blind = ctx._replace(f_true=None, f_late=None)  # what a realisable controller sees
        sig: dict[str, Array] = {}
        dconts = []
        parts, estimates = [u_bl], []
        for comp, comp_roles, cs, ds in zip(comps, roles, conts, discs):
            out, dc = comp.evaluate(cs, ds, ctx if comp.sees_truth else blind)
            for name, role in comp_roles:
                if role is Role.CONTROL:
                    parts.append(out[name])
                elif role is Role.ESTIMATE:
                    estimates.append(out[name])
            sig.update(out)
            dconts.append(dc)
        u_cmd = sum(parts[1:], parts[0])  # eq 13: u_bl + every CONTROL
        f_hat = sum(estimates[1:], estimates[0]) if estimates else zeros_m  # the sum of the ESTIMATEs
        return Evaluation(x_true, x, x_m, e, r, u_bl, u_cmd, f, f_hat, sig, tuple(dconts))

    def true_f(fn: Any, gain: Array, x_true: Array, tau: Array) -> Array:
        """The active segment's f at the true plant state (its gain and matched linear term included)."""
        f = gain * jnp.reshape(fn(x_true[:n_p], tau), (m,))
        return f + run.K_lin @ x_true[:n_p] if loop.has_linear else f

    def derivative(y: OdeState, x_meas: Array, x_m: Array, r: Array, a: Array, f: Array, dconts: tuple) -> OdeState:
        """``a``: the limiter's output; the plant sees it, or the lagged surface."""
        x = y.x
        u = a if not lag else y.surface
        # one run: one small product with [A, B, B_m]; a batch: three, which vectorise better
        dx, dxm = dynamics(mats, x, x_m, u, f, r, fused=not batched)
        if measured:
            dx = dx + A_int @ (x_meas[:n_p] - x[:n_p])
        return OdeState(dx, dxm, dconts, (a - y.surface) / lag if lag else None)

    def make_branch(fn: Any):
        def branch(ops: tuple) -> tuple:
            y, discs, t, k, seg, a_prev, flags, gain, meas, u_late, late_seg = ops
            t_mid = t + 0.5 * dt
            now = evaluate(y, discs, t, t_mid, k, a_prev, flags, fn, gain, meas, late_seg)
            # a command delay hands the actuator the command of d steps ago, held over the step
            a_k, rate_flag, mag_flag = loop.actuator.sample(now.u_cmd if u_late is None else u_late, a_prev, dt)
            k1 = derivative(y, now.x, now.x_m, now.r, a_k, now.f, now.dconts)

            def stage(yc: OdeState, c: float) -> OdeState:
                tc = t + c * dt
                if sampled:
                    # a sampled-data controller: the command and the components' derivatives computed at
                    # t_k are held over the step; the plant, f and the reference model move on
                    xmeas_c, xmc, rc = measure(yc.x, meas), yc.x_m, loop.reference(tc, t_mid)
                    uc, fc, dc = now.u_cmd, true_f(fn, gain, yc.x, tc), now.dconts
                else:
                    ev = evaluate(yc, discs, tc, t_mid, k, a_prev, flags, fn, gain, meas, late_seg)
                    xmeas_c, xmc, rc, uc, fc, dc = ev.x, ev.x_m, ev.r, ev.u_cmd, ev.f, ev.dconts
                ac = loop.actuator.stage(uc if u_late is None else u_late, a_k, c * dt)
                return derivative(yc, xmeas_c, xmc, rc, ac, fc, dc)

            y_new = solver.advance(stage, y, k1, dt)
            rec = {
                "t": t,
                "segment": seg,
                "x": now.x_true,
                "x_m": now.x_m,
                "e": now.e,
                "r": now.r,
                "u_bl": now.u_bl,
                "u_cmd": now.u_cmd,
                "u": a_k if not lag else y.surface,
                "f": now.f,
                "f_hat": now.f_hat,
                "rate_sat": rate_flag,
                "mag_sat": mag_flag,
            }
            for name, val in now.signals.items():
                rec.setdefault(name, val)
            # inf or NaN anywhere makes the sum non-finite (one reduction instead of one per leaf)
            finite = jnp.isfinite(sum(jnp.sum(leaf) for leaf in jax.tree.leaves(y_new)))
            names = sorted(rec) if record is None else record
            # One packed row per step: one write per step is much cheaper than one per signal.
            row = jnp.concatenate([jnp.ravel(rec[nm]).astype(jnp.float64) for nm in names]) if names else None
            return y_new, a_k, (rate_flag, mag_flag), finite, row, {nm: rec[nm] for nm in extrema}, now.u_cmd

        return branch

    branches = [make_branch(fn) for fn in loop.table]
    # Even a single function goes through a conditional: XLA:CPU compiles a step
    # isolated in a branch about 3x faster than the same step inlined in the loop.
    if len(branches) == 1:
        branches = branches * 2

    def step(state: LoopState, k: Array) -> tuple[LoopState, Array | None]:
        for policy in gradients:  # what jax.grad sees (core.gradients); the values are the same
            state = policy.apply(state, k)
        y, discs, a_prev, flags, delays = (
            state.ode,
            state.discs,
            state.a_prev,
            (state.rate_flag, state.mag_flag),
            state.delays,
        )
        t = k * dt
        x_true, x_m, conts = y.x, y.x_m, y.conts
        # the sensors and transport delays: noise n_k, the delayed samples (ring buffers)
        noise = held = u_late = None
        if noisy:
            noise = jnp.where(k == 0, delays.noise, sens.next_noise(run.sensor_key, k, delays.noise, dt))
            delays = dataclasses.replace(delays, noise=noise)
        if d_meas:
            slot = k % d_meas
            held = delays.xbuf[slot]
            delays = dataclasses.replace(delays, xbuf=delays.xbuf.at[slot].set(x_true[:n_p]))
        if d_cmd:
            u_late = delays.ubuf[k % d_cmd]
        meas = (noise, held)
        x = measure(x_true, meas)
        seg = jnp.sum(t + 0.5 * dt >= run.starts[1:])
        gain = run.scale * run.gains[seg]
        late_seg = None
        if late:
            # the segment active `late` steps ago (the first segment before t = 0)
            seg_l = jnp.sum(jnp.maximum(k - late, 0) * dt + 0.5 * dt >= run.starts[1:])
            late_seg = (seg_l, run.scale * run.gains[seg_l])
        # f_true is not known before the segment is chosen: sample() sees zeros there
        truth = None
        if any(comp.sees_truth for comp in comps):
            truth = Truth(
                x_true,
                x_m,
                y.surface,
                None if not d_cmd else jnp.stack([delays.ubuf[(k + i) % d_cmd] for i in range(d_cmd)]),
                active_f(loop, run, *(late_seg if late else (seg, gain))),
            )
        ctx = Context(
            t,
            x,
            x_m,
            x - x_m,
            x[:n_p],
            loop.reference(t, t + 0.5 * dt),
            k,
            -(loop.K @ x),
            a_prev,
            flags[0],
            flags[1],
            zeros_m,
            truth,
            y.surface if lag else a_prev,
            None,
            state.u_cmd_prev,
        )
        blind = ctx._replace(f_true=None, truth=None)
        discs = tuple(
            comp.sample(cs, ds, ctx if comp.sees_truth else blind) for comp, cs, ds in zip(comps, conts, discs)
        )
        ops = (y, discs, t, k, seg, a_prev, flags, gain, meas, u_late, late_seg)
        y_new, a_k, new_flags, finite, row, ext_now, u_cmd = jax.lax.switch(run.fn_ids[seg], branches, ops)
        if d_cmd:
            delays = dataclasses.replace(delays, ubuf=delays.ubuf.at[k % d_cmd].set(u_cmd))
        bad = jnp.where((state.diverged_at < 0) & ~finite, k, state.diverged_at)
        ext = {
            nm: (jnp.minimum(lo, ext_now[nm]), jnp.maximum(hi, ext_now[nm])) for nm, (lo, hi) in state.extrema.items()
        }
        return LoopState(y_new, discs, a_k, new_flags[0], new_flags[1], bad, ext, delays, u_cmd), row

    shapes = dict(signal_layout(loop, tuple(extrema)))
    # Extremes start from the values at t = 0 so that every sample counts.
    ext0 = {name: (jnp.full(shapes[name], jnp.inf), jnp.full(shapes[name], -jnp.inf)) for name in extrema}
    delays0 = DelayLines(
        sens.first_noise(run.sensor_key, n_p) if noisy else None,
        jnp.broadcast_to(run.x_p0, (d_meas, n_p)) if d_meas else None,
        jnp.broadcast_to(run.u0, (d_cmd, m)) if d_cmd else None,
    )
    ode0 = OdeState(x0, x0, conts0, run.u0 if lag else None)
    state0 = LoopState(ode0, discs0, run.u0, zeros_m, zeros_m, jnp.asarray(-1), ext0, delays0, run.u0)
    steps = jnp.arange(n_steps + 1)
    state, rows = jax.lax.scan(step, state0, steps)
    ext_out = {f"{name}_min": lo for name, (lo, _) in state.extrema.items()}
    ext_out.update({f"{name}_max": hi for name, (_, hi) in state.extrema.items()})
    return rows, ext_out, state.diverged_at


def active_f(loop: ClosedLoop, run: Runs, seg: Array, gain: Array) -> Any:
    """``with_f(solve, operand)`` of :class:`~lstmac.controllers.Truth`: ``solve(f, operand)`` with the
    active segment's function (gain and matched linear term included; a conditional over the schedule's
    functions inside ``f``)."""
    m = loop.m

    fn_id = run.fn_ids[seg]
    fns = [lambda x_p, tau, fn=fn: jnp.reshape(fn(x_p, tau), (m,)) for fn in loop.table]

    def f(x_p: Array, tau: Array) -> Array:
        # one conditional per evaluation, so that the solver is compiled once, not once per function
        out = gain * (fns[0](x_p, tau) if len(fns) == 1 else jax.lax.switch(fn_id, fns, x_p, tau))
        return out + run.K_lin @ x_p if loop.has_linear else out

    def with_f(solve: Any, operand: Any) -> Any:
        return solve(f, operand)

    return with_f


def loop_signal_shape(name: str, n: int, m: int, s: int) -> tuple[int, ...]:
    if name in ("x", "x_m", "e"):
        return (n,)
    if name == "r":
        return (s,)
    if name in ("t", "segment"):
        return ()
    return (m,)


def signal_layout(loop: ClosedLoop, record: tuple[str, ...] | None) -> tuple[tuple[str, tuple[int, ...]], ...]:
    """Names and shapes of the packed columns of a rollout (same order as ``scan_loop``)."""
    n_p, m, s = loop.n_p, loop.m, loop.B_m.shape[1]
    n = n_p + s
    shapes = {name: loop_signal_shape(name, n, m, s) for name in LOOP_SIGNALS}
    for comp in loop.components:
        for sig in comp.signals:
            shapes.setdefault(sig, comp.signal_shape(sig, m))
    order = sorted(shapes) if record is None else list(record)
    return tuple((name, shapes[name]) for name in order)


def unpack_signals(rows: Any, layout: tuple[tuple[str, tuple[int, ...]], ...]) -> dict[str, Any]:
    """Named views of packed steps (a JAX array inside the loop, a NumPy array on the host)."""
    out: dict[str, Any] = {}
    col = 0
    for name, shape in layout:
        width = math.prod(shape) if shape else 1
        block = rows[..., col : col + width]
        out[name] = block.reshape(rows.shape[:-1] + shape) if shape else block[..., 0]
        if name == "segment":
            out[name] = out[name].astype("int64")
        col += width
    return out
