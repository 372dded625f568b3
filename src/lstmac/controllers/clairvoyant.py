"""The clairvoyant reference (kind ``clairvoyant``): the best input sequence with full knowledge.

Before a run it computes, knowing the whole uncertainty schedule f and the command r, the input
applied over every step that minimises the run's tracking error, then sends its commands through
the very loop that runs every other controller: the same simulator step, actuator (limits,
within-step ramp, lag), command delay and sensors (:meth:`~lstmac.Simulator.rollout_fn`).  No causal controller can reach
it, because it knows when f will switch; the causal limit is ``mpc``.

* ``objective = "rms"`` (the default) minimises ``mean(e_y^2)`` over the run's samples;
* ``objective = "peak"`` minimises ``max |e_y|`` in its exact epigraph form (a linear program
  per iteration), started from the RMS optimum.

The solver is sequential convex programming (:mod:`lstmac.controllers._trajopt`: the loop's
step linearised along the trajectory, a sparse QP or LP per iteration solved by Clarabel through
cvxpy inside a trust region, each step kept only if the nonlinear loop confirms it), started
from the applied inputs of the perfect-knowledge canceller (``oracle``) in the same loop.  The
optimum is verified by running its commands through the plain loop: the rate and magnitude
limits hold on the applied input and the error sequence is the optimiser's to 1e-7 of its peak (measured: about 1e-9; the optimiser's
step is the loop's, written once more)
(:attr:`~lstmac.Simulator.plan_reports` holds the check, the objective's history, the solver
and wall-clock times).  Without the sensors' noise in its model (it cannot know the noise), its
error is unchanged by it: the noise only reaches the integrator state, and the clairvoyant's
command does not read the measurement.

It is a benchmark device: one optimisation per run, outside the jitted loop, with a progress
bar; ``docs/benchmark.md`` says how the references are read.  It needs the ``refs`` extra
(cvxpy with Clarabel).
"""

from __future__ import annotations

import copy
import time
from typing import Any, ClassVar, Literal

import equinox as eqx
import numpy as np
from pydantic import BaseModel, Field
from tqdm.auto import tqdm

from .._errors import ConfigError
from .._jax import Array, jax, jnp
from .._strict import StrictModel
from ..signals import Role
from ..simulator import Simulator, execute, steps_for
from ._base import BuildContext, Component, Context, LoopModel, require_design, validated
from ._prediction import PerfectModel
from ._trajopt import optimal_inputs, schedule_of
from .oracle import Oracle

__all__ = ["Clairvoyant", "ClairvoyantConfig"]


class ClairvoyantConfig(StrictModel):
    """Settings of the clairvoyant reference (``[controller.clairvoyant]``)."""

    objective: Literal["rms", "peak"] = Field("rms", description="what it minimises: RMS e_y or peak e_y")
    iterations: int = Field(60, ge=1, le=1000, description="sequential convex programming iterations (at most)")
    tolerance: float = Field(1e-7, gt=0, le=1.0,
                             description="stop when an accepted iteration lowers the objective by less (relative)")
    trust: float = Field(0.05, gt=0, le=1e3, description="initial trust-region radius on the inputs (input unit)")
    feedback: bool = Field(False, description="optimise the input added to the baseline's -K x (for a plant "
                           "unstable without it: its inputs replayed open loop amplify every difference)")


class Clairvoyant(Component):
    """The best input sequence with full knowledge of the run (see the module docstring).

    Arguments:
        design: the closed-loop design.
        commands: a fixed command sequence, one per step (N + 1, m), sent as planned; None (the
            default) computes it for each run.
        objective, iterations, tolerance, trust: see :class:`ClairvoyantConfig`.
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
        its = 0 if self.commands is not None else 3 * self.config.iterations * n_steps
        return 8 * (n_steps + 1) * self.m, its

    def init(self, key: Array) -> tuple[None, Array | None]:
        return None, self.commands

    def evaluate(self, cont: None, disc: Array | None, ctx: Context) -> tuple[dict[str, Array], None]:
        if disc is None:
            raise ConfigError("Clairvoyant has no commands: it plans them in Simulator.rollout_fn")
        if self.config.feedback:
            return {"u_clairvoyant": disc}, None                  # added to the baseline's -K x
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
        a0 = np.zeros(m) if u0 is None else np.asarray(u0, dtype=float).reshape(m)
        kw = dict(actuator=model.actuator, reference=model.reference, dt=dt, solver=model.solver,
                  sensors=model.sensors)
        # the start: the perfect-knowledge canceller's command at each step start, as applied
        canceller = Simulator(model.design, [Oracle()], **kw)
        fn_c, runs_c = canceller.rollout_fn(uncertainty, duration=duration, keys=[key], record=("u_cmd", "x", "x_m"),
                                            x_p0=x_p0, u0=u0)
        traj_c = execute(fn_c, runs_c)
        u_cancel = np.asarray(traj_c["u_cmd"])
        arrivals0 = np.concatenate([np.broadcast_to(a0, (delay, m)), u_cancel[: n + 1 - delay]])
        act = model.actuator
        a_init = _applied(act, arrivals0, jnp.asarray(a0), dt)[:n]
        x0 = np.concatenate([np.zeros(self.n_p) if x_p0 is None else np.asarray(x_p0, dtype=float).reshape(self.n_p),
                             np.zeros(model.design.A.shape[0] - self.n_p)])
        perfect = PerfectModel.of(model)
        fb = cfg.feedback
        if fb and delay:
            raise ConfigError("clairvoyant with feedback = true does not model a command delay: use feedback = false")
        # with feedback, the start is the canceller's part over the baseline: -f at each step start
        v_init = None
        if fb:
            x_c = np.asarray(traj_c["x"])
            v_init = (u_cancel + x_c @ np.asarray(model.design.K).T)[:n]
        sched = schedule_of(uncertainty, n, dt)
        stages = ["rms"] if cfg.objective == "rms" else ["rms", "peak"]      # the peak starts from the RMS optimum
        history: list[dict[str, Any]] = []
        solver_seconds = 0.0
        bar = tqdm(total=cfg.iterations * len(stages), desc=f"clairvoyant {uncertainty.name}", leave=False,
                   disable=None)                           # shown on a terminal only
        for objective in stages:
            cmds, info = optimal_inputs(perfect, sched, (x0, x0, a0), jnp.asarray(a0), k0=0, n_steps=n,
                                        a_init=a_init, fixed=np.broadcast_to(a0, (min(delay, n), m)),
                                        objective=objective, iterations=cfg.iterations, tol=cfg.tolerance,
                                        trust=cfg.trust, feedback=np.asarray(model.design.K) if fb else None,
                                        v_init=v_init, progress=lambda i, J: bar.update(1))
            history += [{"stage": objective, **h} for h in info["history"]]
            solver_seconds += info["solver_seconds"]
            a_init, v_init = info["applied"], cmds
        bar.close()
        info = {**info, "history": history, "solver_seconds": solver_seconds}
        arrivals = np.concatenate([cmds, cmds[-1:]])                    # the last step's input reaches no sample
        commands = jnp.asarray(np.concatenate([arrivals[delay:], np.broadcast_to(arrivals[-1], (delay, m))]))
        player = Clairvoyant(model.design, commands=commands, **cfg.model_dump())
        fn, runs = Simulator(model.design, [player], **kw).rollout_fn(
            uncertainty, duration=duration, keys=[key], record=("x", "x_m", "u"), x_p0=x_p0, u0=u0)
        report = self._verify(fn, runs, model, info["e_y"])
        e_c = self._output_error(traj_c)
        report.update({k: info[k] for k in ("objective", "value", "history", "solver_seconds")})
        report.update({"seconds": time.perf_counter() - t_start, "canceller_rms_e_y": float(np.sqrt(np.mean(e_c ** 2))),
                       "canceller_peak_e_y": float(np.max(np.abs(e_c)))})
        return commands, report

    def _output_error(self, traj: Any) -> np.ndarray:
        """``e_y = C_p^T (x_p - x_m,p)`` of a trajectory's samples."""
        return (np.asarray(traj["x"]) - np.asarray(traj["x_m"]))[:, : self.n_p] @ np.asarray(self.C_p)[:, 0]

    def _verify(self, fn: Any, runs: Any, model: LoopModel, e_opt: Array) -> dict[str, Any]:
        """Run the commands through the plain loop: the limits must hold on the applied input and the
        tracking error must be the optimiser's."""
        traj = execute(fn, runs)
        u = np.asarray(traj["u"])
        e = self._output_error(traj)
        act = model.actuator
        rate = np.asarray(getattr(act, "rate_max", np.full(self.m, np.inf)))
        excess_rate = float(np.max(np.abs(np.diff(u, axis=0)) - rate * model.dt)) if len(u) > 1 else -np.inf
        u_min = np.asarray(getattr(act, "u_min", np.full(self.m, -np.inf)))
        u_max = np.asarray(getattr(act, "u_max", np.full(self.m, np.inf)))
        excess_mag = float(np.max(np.maximum(u - u_max, u_min - u)))
        mismatch = float(np.max(np.abs(e - np.asarray(e_opt))))
        scale = float(np.max(np.abs(e))) or 1.0
        tol_rate = 1e-9 * float(np.max(np.where(np.isfinite(rate), rate, 1.0))) * model.dt
        ok = excess_rate <= tol_rate and excess_mag <= 1e-12 and mismatch <= 1e-7 * scale + 1e-12
        if not ok:
            raise ConfigError(f"the clairvoyant optimum failed its check in the plain loop: rate excess "
                              f"{excess_rate:.3g}, magnitude excess {excess_mag:.3g}, error mismatch {mismatch:.3g} "
                              f"(peak error {scale:.3g})")
        return {"verified": True, "rate_excess": excess_rate, "magnitude_excess": excess_mag,
                "error_mismatch": mismatch, "error_mismatch_relative": mismatch / scale}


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
