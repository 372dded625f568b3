"""The clairvoyant reference (kind ``clairvoyant``): the best input sequence with full knowledge.

Before a run it computes, knowing the whole uncertainty schedule f and the command r, the
held command of every step that minimises the run's tracking error through the very loop
that then runs it: the same simulator step, actuator (limits, within-step ramp, lag),
command delay and sensors (:meth:`~lstmac.Simulator.rollout_fn`).  No causal controller can
reach it, because it knows when f will switch; the causal limit is ``mpc``.

* ``objective = "rms"`` (the default) minimises ``mean(e_y^2)`` over the run's samples;
* ``objective = "peak"`` minimises a smooth surrogate of ``max |e_y|``: the L_p norm
  ``(mean |e_y|^p)^(1/p)`` for increasing ``p`` (``peak_orders``, each started from the
  previous optimum and the first from the RMS optimum).  The table reports the true peak.

The variables are the moves ``d_k`` of the commands that reach the actuator, relative to its
previous input, in the box ``|d_k| <= R dt`` (a move on its bound ramps on inside the step;
see :mod:`lstmac.controllers._prediction`), or the commands themselves without a rate limit;
the solver is L-BFGS-B (scipy) with the gradient from ``jax.value_and_grad`` through the loop,
started from the commands of the perfect-knowledge canceller (``oracle``) in the same loop.
The optimum is verified by running its commands through the plain loop: the rate and
magnitude limits hold on the applied input, and the objective matches the optimiser's
(:attr:`~lstmac.Simulator.plan_reports` holds the check, the cost and the time).

It is a benchmark device: one optimisation per run, outside the jitted loop, with a progress
bar; ``docs/benchmark.md`` says how the references are read.
"""

from __future__ import annotations

import copy
import time
from typing import Any, ClassVar, Literal

import equinox as eqx
import numpy as np
import scipy.optimize as sopt
from pydantic import BaseModel, Field
from tqdm.auto import tqdm

from .._errors import ConfigError
from .._jax import Array, jax, jnp
from .._strict import StrictModel
from ..signals import Role
from ..simulator import Simulator, execute, steps_for
from ._base import BuildContext, Component, Context, LoopModel, require_design, validated
from ._prediction import PerfectModel, command_of, move_bounds
from .oracle import Oracle

__all__ = ["Clairvoyant", "ClairvoyantConfig"]


class ClairvoyantConfig(StrictModel):
    """Settings of the clairvoyant reference (``[controller.clairvoyant]``)."""

    objective: Literal["rms", "peak"] = Field("rms", description="what it minimises: RMS e_y or peak e_y")
    iterations: int = Field(400, ge=1, le=100_000, description="L-BFGS-B iterations (per order for the peak)")
    peak_orders: list[float] = Field([8.0, 32.0, 128.0], min_length=1, max_length=10,
                                     description="the orders p of the L_p surrogate of the peak, in turn")
    tolerance: float = Field(1e-12, gt=0, le=1.0, description="L-BFGS-B's relative tolerance on the objective")


class Clairvoyant(Component):
    """The best input sequence with full knowledge of the run (see the module docstring).

    Arguments:
        design: the closed-loop design.
        commands: a fixed command sequence, one per step (N + 1, m), sent as planned; None (the
            default) computes it for each run.
        objective, iterations, peak_orders, tolerance: see :class:`ClairvoyantConfig`.
    """

    kind: ClassVar[str] = "clairvoyant"
    Config: ClassVar[type[BaseModel]] = ClairvoyantConfig
    streams: ClassVar[bool] = True

    config: ClairvoyantConfig = eqx.field(static=True)
    C_p: Array
    m: int = eqx.field(static=True)
    n_p: int = eqx.field(static=True)
    commands: Array | None = None
    loop: Any = eqx.field(static=True, default=None)

    def __init__(self, design: Any, *, commands: Array | None = None, loop: Any = None, **values: Any) -> None:
        design = require_design(design, "Clairvoyant")
        self.config = validated(ClairvoyantConfig, "Clairvoyant (clairvoyant)", values)
        self.C_p = jnp.asarray(design.plant.C_p)
        self.m, self.n_p = design.plant.m, design.plant.n_p
        if commands is not None:
            commands = jnp.asarray(commands, dtype=float)
            if commands.ndim != 2 or commands.shape[1] != self.m:
                raise ConfigError(f"Clairvoyant commands must have shape (steps, {self.m}), got {commands.shape}")
        self.commands = commands
        self.loop = loop

    @classmethod
    def from_config(cls, config: ClairvoyantConfig, build: BuildContext) -> Clairvoyant:
        return cls(build.design, **config.model_dump())

    def attach(self, model: LoopModel) -> Clairvoyant:
        attached = copy.copy(self)
        object.__setattr__(attached, "loop", _Loop(model))       # a static field: not a tree leaf
        return attached

    def signal_roles(self) -> dict[str, Role]:
        return {"u_clairvoyant": Role.CONTROL}

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.config.model_dump()}

    def needs_plan(self) -> bool:
        return self.commands is None

    def footprint(self, n_steps: int) -> tuple[int, int]:
        cfg = self.config
        stages = 1 + (len(cfg.peak_orders) if cfg.objective == "peak" else 0)
        return 8 * (n_steps + 1) * self.m, 0 if self.commands is not None else 3 * stages * cfg.iterations * n_steps

    def init(self, key: Array) -> tuple[None, Array | None]:
        return None, self.commands

    def evaluate(self, cont: None, disc: Array | None, ctx: Context) -> tuple[dict[str, Array], None]:
        if disc is None:
            raise ConfigError("Clairvoyant has no commands: it plans them in Simulator.rollout_fn")
        return {"u_clairvoyant": disc - ctx.u_bl}, None           # the loop hands it this step's command

    # ------------------------------------------------------------------ the plan
    def plan(self, simulator: Any, uncertainty: Any, *, duration: float, key: Array, x_p0: Any,
             u0: Any) -> tuple[Array, dict[str, Any]]:
        if self.loop is None:
            raise ConfigError("Clairvoyant plans inside a Simulator, which gives it the loop")
        t_start = time.perf_counter()
        model: LoopModel = self.loop.model
        cfg = self.config
        dt, m = model.dt, self.m
        n = steps_for(duration, dt)
        delay = 0 if model.sensors is None else model.sensors.command_delay(dt)
        a0 = jnp.zeros(m) if u0 is None else jnp.asarray(u0, dtype=float).reshape(m)
        kw = dict(actuator=model.actuator, reference=model.reference, dt=dt, solver=model.solver,
                  sensors=model.sensors)
        # the start: the perfect-knowledge canceller's command at each step start
        canceller = Simulator(model.design, [Oracle()], **kw)
        fn_c, runs_c = canceller.rollout_fn(uncertainty, duration=duration, keys=[key], record=("u_cmd", "x", "x_m"),
                                            x_p0=x_p0, u0=u0)
        traj_c = execute(fn_c, runs_c)
        u_cancel = np.asarray(traj_c["u_cmd"])
        arrivals0 = np.concatenate([np.broadcast_to(np.asarray(a0), (delay, m)), u_cancel[: n + 1 - delay]])
        player = Clairvoyant(model.design, commands=jnp.zeros((n + 1, m)), **cfg.model_dump())
        fn, runs = Simulator(model.design, [player], **kw).rollout_fn(
            uncertainty, duration=duration, keys=[key], record=("x", "x_m", "u"), x_p0=x_p0, u0=u0)
        perfect = PerfectModel.of(model)
        lo, hi = move_bounds(perfect, m)
        rate_limited = bool(np.all(np.isfinite(np.asarray(hi))))
        act = model.actuator

        def arrivals_of(z: Array) -> Array:
            """The command reaching the actuator at each step (N + 1, m)."""
            if not rate_limited:
                return jnp.concatenate([jnp.broadcast_to(a0, (delay, m)), z.reshape(n + 1 - delay, m)])
            moves = z.reshape(n + 1 - delay, m)

            def step(a_prev: Array, d: Array) -> tuple[Array, Array]:
                u = command_of(perfect, a_prev, d)
                return act.sample(u, a_prev, dt)[0], u

            a_first = a0
            for _ in range(delay):                  # the buffer's first commands: the initial position
                a_first = act.sample(a0, a_first, dt)[0]
            _, us = jax.lax.scan(step, a_first, moves)
            return jnp.concatenate([jnp.broadcast_to(a0, (delay, m)), us])

        def emitted(z: Array) -> Array:
            """What the player sends at each step: the command that arrives ``delay`` steps later."""
            arr = arrivals_of(z)
            return jnp.concatenate([arr[delay:], jnp.broadcast_to(arr[-1], (delay, m))])

        def with_commands(commands: Array) -> Any:
            return runs._replace(init=((None, commands),))

        def errors(z: Array) -> Array:
            traj = fn(with_commands(emitted(z)))
            e = traj["x"][:, : self.n_p] - traj["x_m"][:, : self.n_p]
            return e @ self.C_p[:, 0]

        def rms_loss(z: Array) -> Array:
            e = errors(z)
            return jnp.mean(e * e)

        def lp_loss(z: Array, p: float) -> Array:
            a = jnp.abs(errors(z))
            s = jax.lax.stop_gradient(jnp.max(a)) + 1e-300
            return s * jnp.mean((a / s) ** p) ** (1.0 / p)

        # the start: the canceller's commands as moves (clipped into the box)
        if rate_limited:
            prev = np.concatenate([np.asarray(a0)[None], np.asarray(_applied(act, arrivals0, a0, dt))[:-1]])
            z0 = np.clip(arrivals0[delay:] - prev[delay:], np.asarray(lo), np.asarray(hi)).ravel()
            bounds = [(float(a), float(b)) for a, b in zip(np.tile(np.asarray(lo), n + 1 - delay),
                                                          np.tile(np.asarray(hi), n + 1 - delay))]
        else:
            z0 = arrivals0[delay:].ravel()
            bounds = None
        stages: list[tuple[str, Any]] = [("rms", rms_loss)]
        if cfg.objective == "peak":
            stages += [(f"L{p:g}", (lambda z, p=p: lp_loss(z, p))) for p in cfg.peak_orders]
        z = np.asarray(z0, dtype=float)
        history = []
        bar = tqdm(total=cfg.iterations * len(stages), desc=f"clairvoyant {uncertainty.name}", leave=False,
                   disable=None)
        for name, loss in stages:
            scale = float(loss(jnp.asarray(z))) or 1.0
            vg = jax.jit(jax.value_and_grad(lambda zz, loss=loss, scale=scale: loss(zz) / scale))

            def fun(zz: np.ndarray) -> tuple[float, np.ndarray]:
                v, g = vg(jnp.asarray(zz))
                return float(v), np.asarray(g, dtype=float)

            res = sopt.minimize(fun, z, jac=True, method="L-BFGS-B", bounds=bounds,
                                options={"maxiter": cfg.iterations, "ftol": cfg.tolerance, "gtol": 1e-14,
                                         "maxcor": 30},
                                callback=lambda *_: bar.update(1))
            z = np.asarray(res.x, dtype=float)
            history.append({"stage": name, "value": float(res.fun) * scale, "iterations": int(res.nit),
                            "evaluations": int(res.nfev), "message": str(res.message)})
        bar.close()
        commands = emitted(jnp.asarray(z))
        report = self._verify(fn, with_commands(commands), model, errors(jnp.asarray(z)))
        report.update({"objective": cfg.objective, "stages": history, "seconds": time.perf_counter() - t_start,
                       "canceller_rms_e_y": float(np.sqrt(np.mean(np.square(
                           (np.asarray(traj_c["x"]) - np.asarray(traj_c["x_m"]))[:, : self.n_p]
                           @ np.asarray(self.C_p)[:, 0]))))})
        return commands, report

    def _verify(self, fn: Any, runs: Any, model: LoopModel, e_opt: Array) -> dict[str, Any]:
        """Run the commands through the plain loop: the limits must hold on the applied input and the
        tracking error must be the optimiser's."""
        traj = execute(fn, runs)
        u = np.asarray(traj["u"])
        e = (np.asarray(traj["x"]) - np.asarray(traj["x_m"]))[:, : self.n_p] @ np.asarray(self.C_p)[:, 0]
        act = model.actuator
        rate = np.asarray(getattr(act, "rate_max", np.full(self.m, np.inf)))
        excess_rate = float(np.max(np.abs(np.diff(u, axis=0)) - rate * model.dt)) if len(u) > 1 else -np.inf
        u_min = np.asarray(getattr(act, "u_min", np.full(self.m, -np.inf)))
        u_max = np.asarray(getattr(act, "u_max", np.full(self.m, np.inf)))
        excess_mag = float(np.max(np.maximum(u - u_max, u_min - u)))
        mismatch = float(np.max(np.abs(e - np.asarray(e_opt))))
        scale = float(np.max(np.abs(e))) or 1.0
        tol_rate = 1e-9 * float(np.max(np.where(np.isfinite(rate), rate, 1.0))) * model.dt
        ok = excess_rate <= tol_rate and excess_mag <= 1e-12 and mismatch <= 1e-9 * scale
        if not ok:
            raise ConfigError(f"the clairvoyant optimum failed its check in the plain loop: rate excess "
                              f"{excess_rate:.3g}, magnitude excess {excess_mag:.3g}, error mismatch {mismatch:.3g}")
        return {"verified": True, "rate_excess": excess_rate, "magnitude_excess": excess_mag,
                "error_mismatch": mismatch}


class _Loop:
    """The loop a clairvoyant plans in, held by identity (a static field needs a hashable value)."""

    def __init__(self, model: LoopModel) -> None:
        self.model = model

    def __hash__(self) -> int:
        return id(self)

    def __eq__(self, other: object) -> bool:
        return other is self


def _applied(act: Any, commands: np.ndarray, a0: Array, dt: float) -> np.ndarray:
    """The limiter's output for a command sequence (the actuator at each step start)."""
    def step(a: Array, u: Array) -> tuple[Array, Array]:
        a = act.sample(u, a, dt)[0]
        return a, a

    return np.asarray(jax.lax.scan(step, jnp.asarray(a0), jnp.asarray(commands))[1])
