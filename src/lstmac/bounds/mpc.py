"""The causal limit (kind ``mpc``): receding-horizon control with a perfect model.

At every step start ``t_k`` it solves, from the true state (no noise, no delay),

    min over the moves d_0..d_(H-1)   sum_(j=1..H) |C_p^T e_p,j|^2 + w |e_p,j|^2 + rho |d|^2
    subject to                        the loop's step (:mod:`lstmac.bounds._prediction`),
                                      |d_j| <= R dt (a move on its bound also ramps inside the step)

with ``e_p = x_p - x_m,p`` predicted by the loop's own step: its actuator (the limiter at
the step start and inside the step, the lag), solver and reference model, the commands
already sent under a command delay, the plant, and the uncertainty function *active now*
assumed to persist (``Truth.with_f``); the command ``r`` is held at its present value.  It
knows nothing of the future switches, so it is the best a causal controller with the
canceller's information can do, up to the horizon and the solver's accuracy.  The first
command is sent through the actuator like any other controller's.

The problem is solved by Gauss-Newton: the predicted errors are linearised in the moves
(``jax.jacfwd`` through the prediction), and each linearisation's box-constrained
least-squares problem is solved exactly by coordinate descent (a fixed number of sweeps); a
step that does not lower the true cost is not taken.  Move blocking keeps the problem small:
``moves`` free moves over the ``horizon``, the first steps one move each
(:func:`~lstmac.bounds._prediction.blocks`).  Everything runs inside the jitted loop.

At every step it also predicts the perfect-knowledge canceller's law ``u = -K x - f`` over the
same horizon (:func:`~lstmac.bounds._prediction.predict_policy`, the law evaluated at every
solver stage as the loop evaluates ``oracle``) and applies whichever of the two predicts the lower
tracking cost over the horizon and a tail as long after it under the canceller's law (the cost
to go): where the limits do not bind (the ideal setting, small uncertainties) no sampled command
matches a law evaluated at every stage, and there ``mpc`` is the canceller.

The reference is a benchmark device, not a controller to fly: it reads the loop's truth,
which no realisable controller may (``docs/benchmark.md``, "bounds").

``mpc-measured`` (:class:`MeasuredMPC`) is the same problem, horizon and solver told of each change of
the uncertainty ``late`` samples late (default 1): at step k it predicts with the function of the
segment active at ``t_(k-late)``, as a controller that measures learns of a switch at ``t_k`` only
from the sample at ``t_(k+1)``.  It is the limit a measuring controller can reach (up to the horizon
and the solver), where ``mpc`` bounds the information.  Both read the noise-free state and model the
lag and the command delay, so in the real setting they stay lower references.
"""

from __future__ import annotations

from typing import Any, ClassVar

import equinox as eqx
import numpy as np
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac._strict import StrictModel
from lstmac.bounds._prediction import PerfectModel, PredictionState, blocks, move_bounds, predict, predict_policy
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import BuildContext, Component, Context, LoopModel, require_design, validated
from lstmac.core.signals import Role

__all__ = ["MPC", "MPCConfig", "MeasuredMPC", "MeasuredMPCConfig"]


def _cost(e: Array, C: Array, sw: float) -> Array:
    """The tracking part of the cost of a predicted error sequence (H, n_p)."""
    return jnp.sum((e @ C) ** 2) + sw * sw * jnp.sum(e * e)


class MPCConfig(StrictModel):
    """Settings of the receding-horizon reference (``[controller.mpc]``)."""

    horizon: float = Field(0.5, gt=0, le=10.0, description="prediction horizon in seconds (default 0.5)")
    moves: int = Field(8, ge=1, le=50, description="free moves over the horizon (move blocking; default 8)")
    iterations: int = Field(3, ge=1, le=20, description="Gauss-Newton iterations per step (default 3)")
    sweeps: int = Field(30, ge=1, le=1000, description="coordinate-descent sweeps per least-squares problem")
    state_weight: float = Field(
        0.01, ge=0, le=1e6, description="weight of every plant state's error beside the output's (default 0.01)"
    )
    move_weight: float = Field(1e-6, ge=0, le=1e6, description="weight rho of the moves (regularisation)")


class MPC(Component):
    """Receding-horizon control with a perfect model (see the module docstring).

    Arguments:
        design: the closed-loop design.
        horizon, moves, iterations, sweeps, state_weight, move_weight: see :class:`MPCConfig`.
    """

    kind: ClassVar[str] = "mpc"
    sees_truth: ClassVar[bool] = True
    Config: ClassVar[type[BaseModel]] = MPCConfig
    reads_truth: ClassVar[bool] = True

    config: MPCConfig = eqx.field(static=True)
    K: Array
    m: int = eqx.field(static=True)
    model: PerfectModel | None = None

    def __init__(self, design: ClosedLoopDesign, *, model: PerfectModel | None = None, **values: Any) -> None:
        design = require_design(design, "MPC")
        self.config = validated(type(self).Config, f"{type(self).__name__} ({self.kind})", values)
        self.K = jnp.asarray(design.K)
        self.m = design.plant.m
        self.model = model

    @classmethod
    def from_config(cls, config: MPCConfig, build: BuildContext) -> MPC:
        return cls(build.design, **config.model_dump())

    def check(self, design: ClosedLoopDesign) -> None:
        if self.K.shape != design.K.shape or not np.allclose(np.asarray(self.K), design.K, rtol=1e-12):
            raise ConfigError("this MPC was built for another design: build it with MPC(design)")

    def attach(self, model: LoopModel) -> MPC:
        return eqx.tree_at(lambda c: c.model, self, PerfectModel.of(model), is_leaf=lambda v: v is None)

    def signal_roles(self) -> dict[str, Role]:
        return {"u_mpc": Role.CONTROL}

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.config.model_dump()}

    # ------------------------------------------------------------------ the horizon
    def steps(self) -> int:
        if self.model is None:
            raise ConfigError("MPC runs inside a Simulator, which gives it the loop's model")
        return max(1, int(round(self.config.horizon / self.model.dt)))

    def _check_horizon(self, n_pending: int) -> int:
        H = self.steps()
        cfg, dt = self.config, self.model.dt  # type: ignore[union-attr]  (steps() checked the model)
        if H <= n_pending:
            raise ConfigError(
                f"the MPC horizon of {H} step(s) does not reach past the command delay of {n_pending} "
                "step(s): lengthen [controller.mpc] horizon"
            )
        if H - n_pending < cfg.moves:
            raise ConfigError(
                f"[controller.{self.kind}] horizon = {cfg.horizon:g} s is {H} step(s) of dt = {dt:g} s and leaves "
                f"{H - n_pending} after the command delay, fewer than its moves = {cfg.moves} (one step per move at "
                f"least): give a horizon of at least {(cfg.moves + n_pending) * dt:g} s or lower moves"
            )
        return H

    def footprint(self, n_steps: int) -> tuple[int, int]:
        cfg = self.config
        m = self.m
        per_step = cfg.iterations * self.steps() * (cfg.moves * m + 3)
        return 0, int((n_steps + 1) * per_step)

    def init(self, key: Array) -> tuple[None, tuple[Array, Array, Array]]:
        m = self.m
        return None, (jnp.zeros((self.config.moves, m)), jnp.zeros(m), jnp.asarray(0.0))

    def evaluate(self, cont: None, disc: tuple[Array, Array, Array], ctx: Context) -> tuple[dict[str, Array], None]:
        held = disc[1] - ctx.u_bl
        if self.model is not None and (self.model.sensors_delay or self.model.held):
            return {"u_mpc": held}, None  # under a command delay every command is held
        # the canceller's law is evaluated at every stage, as the loop evaluates the canceller
        f = ctx.f_late if self.late_truth else ctx.f_true
        return {"u_mpc": jnp.where(disc[2] > 0, -f, held)}, None

    def sample(self, cont: None, disc: tuple[Array, Array, Array], ctx: Context) -> tuple[Array, Array, Array]:
        if ctx.truth is None:
            raise ConfigError("MPC needs the loop's truth at the step start (it runs inside a Simulator)")
        model, cfg, truth = self.model, self.config, ctx.truth
        m, n_p = self.m, model.n_p
        pending = truth.pending
        n_pending = 0 if pending is None else pending.shape[0]
        H = self._check_horizon(n_pending)
        blk = blocks(H - n_pending, cfg.moves)
        idx, n_moves = jnp.asarray(blk), int(blk[-1]) + 1
        lo, hi = move_bounds(model, m)
        lo, hi = jnp.broadcast_to(lo, (n_moves, m)).ravel(), jnp.broadcast_to(hi, (n_moves, m)).ravel()
        C = model.C_p
        surface = truth.surface if truth.surface is not None else jnp.zeros(m)
        state = PredictionState(truth.x, truth.x_m, surface, ctx.u_prev)
        sw, rho = float(np.sqrt(cfg.state_weight)), float(np.sqrt(cfg.move_weight))

        def solve(f: Any, D0: Array) -> tuple[Array, Array]:
            def moves_of(z: Array) -> Array:
                D = z.reshape(n_moves, m)
                # a command sent now arrives after the delay: the moves start there
                own = D[idx]
                return jnp.concatenate([jnp.zeros((n_pending, m)), own]) if n_pending else own

            def residual(z: Array) -> Array:
                xs, xms, _, _ = predict(model, f, state, ctx.t, ctx.r, moves_of(z), pending)
                e = xs[:, :n_p] - xms[:, :n_p]
                return jnp.concatenate([(e @ C).ravel(), sw * e.ravel(), rho * z])

            def cost(z: Array) -> Array:
                res = residual(z)
                return res @ res

            def gauss_newton(_: int, z: Array) -> Array:
                res = residual(z)
                J = jax.jacfwd(residual)(z)
                Hm = J.T @ J
                g = J.T @ res
                # Levenberg-Marquardt damping: a move the linearisation cannot see stays put
                Hm = Hm + (1e-6 * jnp.mean(jnp.diag(Hm)) + 1e-300) * jnp.eye(z.shape[0])
                diag = jnp.diag(Hm)

                def sweep(_: int, dz: Array) -> Array:
                    def coord(i: int, dz: Array) -> Array:
                        grad_i = g[i] + Hm[i] @ dz
                        new = jnp.clip(dz[i] - grad_i / diag[i], lo[i] - z[i], hi[i] - z[i])
                        return dz.at[i].set(new)

                    return jax.lax.fori_loop(0, z.shape[0], coord, dz)

                dz = jax.lax.fori_loop(0, cfg.sweeps, sweep, jnp.zeros_like(z))
                # the full step, else half of it, else none: whichever costs least
                c0, c1, c2 = cost(z), cost(z + dz), cost(z + 0.5 * dz)
                best = jnp.where(c1 <= c2, z + dz, z + 0.5 * dz)
                return jnp.where(jnp.minimum(c1, c2) < c0, best, z)

            # the start: the last plan, or the canceller's moves (averaged over each block), whichever
            # predicts less
            zero_offsets = jnp.zeros((H, m))
            xs_c, xms_c, us_c, end_c, a_c = predict_policy(model, self.K, f, state, ctx.t, ctx.r, zero_offsets, pending)
            d_c = jnp.diff(jnp.concatenate([ctx.u_prev[None], a_c]), axis=0)[n_pending:]
            z_c = jnp.clip(
                (jax.ops.segment_sum(d_c, idx, n_moves) / jnp.bincount(idx, length=n_moves)[:, None]).ravel(), lo, hi
            )
            z_last = jnp.clip(D0.ravel(), lo, hi)
            z0 = jnp.where(cost(z_c) < cost(z_last), z_c, z_last)
            z = jax.lax.fori_loop(0, cfg.iterations, gauss_newton, z0)
            xs, xms, us, end = predict(model, f, state, ctx.t, ctx.r, moves_of(z), pending)
            # the other candidate: the canceller's law over the horizon (no offset); each candidate is
            # judged over the horizon and a tail as long after it, under the canceller's law (the cost
            # to go), so that a plan that buys a low cost inside the horizon with a worse state at its
            # end loses to the canceller
            t_end = ctx.t + H * model.dt
            tail = jnp.zeros((H, m))
            xs_t, xms_t, _, _, _ = predict_policy(model, self.K, f, end, t_end, ctx.r, tail, None)
            xs_ct, xms_ct, _, _, _ = predict_policy(model, self.K, f, end_c, t_end, ctx.r, tail, None)
            J_plan = _cost(xs[:, :n_p] - xms[:, :n_p], C, sw) + _cost(xs_t[:, :n_p] - xms_t[:, :n_p], C, sw)
            J_cancel = _cost(xs_c[:, :n_p] - xms_c[:, :n_p], C, sw) + _cost(xs_ct[:, :n_p] - xms_ct[:, :n_p], C, sw)
            cancel = J_cancel <= J_plan
            u_send = jnp.where(cancel, us_c[n_pending], us[n_pending])
            return z.reshape(n_moves, m), u_send, cancel.astype(jnp.float64)

        return truth.with_f(solve, disc[0])


class MeasuredMPCConfig(MPCConfig):
    """Settings of the receding-horizon reference told late (``[controller.mpc-measured]``)."""

    late: int = Field(
        1,
        ge=1,
        le=100,
        description="samples by which it learns of each change of the uncertainty "
        "(default 1: what a measurement reveals)",
    )


class MeasuredMPC(MPC):
    """``mpc`` told of each switch ``late`` samples late (see the module docstring)."""

    kind: ClassVar[str] = "mpc-measured"
    Config: ClassVar[type[BaseModel]] = MeasuredMPCConfig

    @property
    def late_truth(self) -> int:
        return int(self.config.late)
