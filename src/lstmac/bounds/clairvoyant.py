"""The clairvoyant reference (kind ``clairvoyant``): the best input sequence with full knowledge.

Before a run it computes, knowing the whole uncertainty schedule f and the command r, the input
applied over every step that minimises the run's tracking error, then sends its commands through
the very loop that runs every other controller: the same simulator step, actuator (limits,
within-step ramp, lag), command delay and sensors (:meth:`~lstmac.Simulator.rollout_fn`).  No causal controller can reach
it, because it knows when f will switch; the causal limit is ``mpc``.

* ``objective = "rms"`` (the default) minimises ``mean(e_y^2)`` over the run's samples;
* ``objective = "peak"`` minimises ``max |e_y|`` in its exact epigraph form (a linear program
  per iteration), started from the RMS optimum.

It optimises over each input family of ``laws`` and keeps the best: ``held`` (the input of each
step, held over it, with the actuator's within-step ramp), ``canceller`` (an offset held over each
step on top of the canceller's ``-K x - f(x, t)``, evaluated at every solver stage as the loop
evaluates every controller; ``v = 0`` is the canceller itself) and ``baseline`` (an offset over
``-K x``, for a plant unstable without its baseline, whose inputs replayed open loop amplify every
difference).  The default is ``["held", "canceller"]``: where the limits bind (b747 paper-test x 1)
the held inputs win by far; where they barely bind (x 0.1) no held command matches the
stage-evaluated canceller, and the canceller's family wins, so the reference is never above the
canceller.  The stage-evaluated families cannot model a command delay: under one only ``held`` runs
(the plan report's ``laws_skipped`` says so).

The solver is sequential convex programming (:mod:`lstmac.bounds._trajopt`: the loop's
step linearised along the trajectory, a sparse QP or LP per iteration solved by Clarabel through
cvxpy inside a trust region, each step kept only if the nonlinear loop confirms it), started
from the perfect-knowledge canceller (``oracle``) in the same loop.  The
optimum is verified by running its commands through the plain loop: the rate and magnitude
limits hold on the applied input and the error sequence is the optimiser's to 1e-7 of its peak (measured: about 1e-9; the optimiser's
step is the loop's, written once more)
(:attr:`~lstmac.Simulator.plan_reports` holds the check, the objective's history, the solver
and wall-clock times).  Without the sensors' noise in its model (it cannot know the noise), its
error is unchanged by it: the noise only reaches the integrator state, and the clairvoyant's
command does not read the measurement.

It is a benchmark device: one optimisation per run, outside the jitted loop, with a progress
bar; ``docs/benchmark.md`` says how the bounds are read.  It needs the ``refs`` extra
(cvxpy with Clarabel).
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import equinox as eqx
import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, Field, field_validator, model_validator
from tqdm.auto import tqdm

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac._strict import StrictModel
from lstmac.bounds._prediction import PerfectModel
from lstmac.bounds._trajopt import optimal_inputs, schedule_of
from lstmac.bounds.oracle import Oracle
from lstmac.core.component import BuildContext, Component, Context, LoopModel, require_design, validated
from lstmac.core.planner import Planner
from lstmac.core.signals import Role
from lstmac.core.simulator import Simulator, execute, steps_for
from lstmac.core.uncertainty import Uncertainty

if TYPE_CHECKING:
    from lstmac.core.baseline import ClosedLoopDesign

__all__ = ["Clairvoyant", "ClairvoyantConfig", "ClairvoyantInputs"]


Law = Literal["held", "baseline", "canceller"]
#: the input families, in the order of their index in a plan
LAWS: tuple[str, ...] = ("held", "baseline", "canceller")
#: a mean square output error at or below this (rad^2) is exact: round-off, which no family lowers
EXACT = 1e-24


class ClairvoyantConfig(StrictModel):
    """Settings of the clairvoyant reference (``[controller.clairvoyant]``)."""

    objective: Literal["rms", "peak"] = Field("rms", description="what it minimises: RMS e_y or peak e_y")
    iterations: int = Field(60, ge=1, le=1000, description="sequential convex programming iterations (at most)")
    tolerance: float = Field(
        1e-7, gt=0, le=1.0, description="stop when an accepted iteration lowers the objective by less (relative)"
    )
    trust: float = Field(0.05, gt=0, le=1e3, description="initial trust-region radius on the inputs (input unit)")
    laws: list[Law] = Field(
        ["held", "canceller"],
        min_length=1,
        description="the input families optimised, the best kept: 'held' (the input of each "
        "step, held over it), 'baseline' (an offset held over each step, added to -K x evaluated "
        "at every solver stage: for a plant unstable without its baseline, whose inputs replayed "
        "open loop amplify every difference), 'canceller' (an offset over the canceller's "
        "-K x - f(x, t), evaluated at every stage: it holds the canceller itself)",
    )

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        if isinstance(data, dict) and "feedback" in data:
            raise ValueError(
                "clairvoyant's 'feedback' is now 'laws': feedback = true is laws = ['baseline'], "
                "feedback = false laws = ['held']"
            )
        return data

    @field_validator("laws")
    @classmethod
    def _distinct(cls, laws: list[str]) -> list[str]:
        if len(set(laws)) != len(laws):
            raise ValueError(f"laws must be distinct, got {laws}")
        return laws


class ClairvoyantInputs(Component):
    """The player of a clairvoyant plan: it sends one command per step through the loop.

    Arguments:
        design: the closed-loop design.
        config: the planner's settings (:class:`ClairvoyantConfig`: its summary and its cost).
        commands: a fixed command sequence, one per step (N + 1, m); None (what the planner's player
            holds) takes the plan of each run as its discrete state.
        law: the family ``commands`` belong to (one of :class:`ClairvoyantConfig`'s ``laws``):
            ``held`` sends them as they are, ``baseline`` adds them to ``-K x``, ``canceller`` to
            ``-K x - f(x, t)``.
    """

    kind: ClassVar[str] = "clairvoyant"
    sees_truth: ClassVar[bool] = True

    config: ClairvoyantConfig = eqx.field(static=True)
    m: int = eqx.field(static=True)
    commands: Array | None = None
    law: str = eqx.field(static=True, default="held")

    def __init__(
        self,
        design: ClosedLoopDesign,
        *,
        config: ClairvoyantConfig | None = None,
        commands: Array | None = None,
        law: str = "held",
    ) -> None:
        design = require_design(design, "ClairvoyantInputs")
        self.config = config if config is not None else ClairvoyantConfig()
        self.m = design.plant.m
        if commands is not None:
            commands = jnp.asarray(commands, dtype=float)
            if commands.ndim != 2 or commands.shape[1] != self.m:
                raise ConfigError(f"Clairvoyant commands must have shape (steps, {self.m}), got {commands.shape}")
        if law not in LAWS:
            raise ConfigError(f"Clairvoyant law must be 'held', 'baseline' or 'canceller', got {law!r}")
        self.commands = commands
        self.law = law

    def signal_roles(self) -> dict[str, Role]:
        return {"u_clairvoyant": Role.CONTROL}

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.config.model_dump()}

    def footprint(self, n_steps: int) -> tuple[int, int]:
        # the plan in the discrete state, and the planner's iterations (a few rollouts' worth per iteration)
        its = 0 if self.commands is not None else 3 * self.config.iterations * n_steps
        return 8 * (n_steps + 1) * self.m, its

    def init(self, key: Array) -> tuple[None, tuple[Array, Array] | None]:
        if self.commands is None:
            return None, None
        return None, (self.commands, jnp.asarray(LAWS.index(self.law)))

    def evaluate(self, cont: None, disc: tuple[Array, Array] | None, ctx: Context) -> tuple[dict[str, Array], None]:
        if disc is None:
            raise ConfigError("ClairvoyantInputs has no commands: give them, or run the Clairvoyant planner")
        commands, law = disc  # the whole plan, and its family (each run plans its own)
        cmd = commands[ctx.step]  # this step's command
        u = jnp.select(
            [law == LAWS.index("baseline"), law == LAWS.index("canceller")],
            [
                cmd,  # added to the baseline's -K x
                cmd - ctx.f_true,
            ],  # and the true -f, at every stage
            cmd - ctx.u_bl,
        )  # held: the loop hands it this step's command
        return {"u_clairvoyant": u}, None


class Clairvoyant(Planner):
    """The best input sequence with full knowledge of the run (see the module docstring): a planner
    around rollouts of the loop, whose player (:class:`ClairvoyantInputs`) sends the plan.

    Arguments:
        design: the closed-loop design.
        objective, iterations, tolerance, trust, laws: see :class:`ClairvoyantConfig`.
    """

    kind: ClassVar[str] = "clairvoyant"
    Config: ClassVar[type[BaseModel]] = ClairvoyantConfig

    def __init__(self, design: ClosedLoopDesign, **values: Any) -> None:
        self.design = require_design(design, "Clairvoyant")
        self.config: ClairvoyantConfig = validated(ClairvoyantConfig, "Clairvoyant (clairvoyant)", values)
        self.C_p = np.asarray(self.design.plant.C_p)
        self.m, self.n_p = self.design.plant.m, self.design.plant.n_p

    @classmethod
    def from_config(cls, config: ClairvoyantConfig, build: BuildContext) -> Clairvoyant:
        return cls(build.design, **config.model_dump())

    def player(self) -> ClairvoyantInputs:
        return ClairvoyantInputs(self.design, config=self.config)

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, **self.config.model_dump()}

    # ------------------------------------------------------------------ the plan
    def plan(
        self,
        model: LoopModel,
        uncertainty: Uncertainty,
        *,
        duration: float,
        key: Array,
        x_p0: ArrayLike | None,
        u0: ArrayLike | None,
    ) -> tuple[tuple[Array, Array], dict[str, Any]]:
        t_start = time.perf_counter()
        cfg = self.config
        dt, m = model.dt, self.m
        n = steps_for(duration, dt)
        delay = 0 if model.sensors is None else model.sensors.command_delay(dt)
        a0 = np.zeros(m) if u0 is None else np.asarray(u0, dtype=float).reshape(m)
        kw = dict(
            actuator=model.actuator,
            reference=model.reference,
            dt=dt,
            solver=model.solver,
            sensors=model.sensors,
            sampling=model.sampling,
        )
        # the start: the perfect-knowledge canceller's command at each step start, as applied
        canceller = Simulator(model.design, [Oracle()], **kw)
        fn_c, runs_c = canceller.rollout_fn(
            uncertainty, duration=duration, keys=[key], record=("u_cmd", "x", "x_m"), x_p0=x_p0, u0=u0
        )
        traj_c = execute(fn_c, runs_c)
        u_cancel = np.asarray(traj_c["u_cmd"])
        arrivals0 = np.concatenate([np.broadcast_to(a0, (delay, m)), u_cancel[: n + 1 - delay]])
        act = model.actuator
        a_init = _applied(act, arrivals0, jnp.asarray(a0), dt)[:n]
        x0 = np.concatenate(
            [
                np.zeros(self.n_p) if x_p0 is None else np.asarray(x_p0, dtype=float).reshape(self.n_p),
                np.zeros(model.design.A.shape[0] - self.n_p),
            ]
        )
        perfect = PerfectModel.of(model)
        K = np.asarray(model.design.K)
        stage_laws = [law for law in cfg.laws if law != "held"]
        if delay and stage_laws:
            if "held" not in cfg.laws:
                raise ConfigError(
                    f"the clairvoyant's laws {stage_laws} are evaluated at every solver stage, which a "
                    "command delay does not allow: use laws = ['held']"
                )
        laws = [law for law in cfg.laws if law == "held" or not delay]
        # the canceller's family first: where its start is already exact (no limit binds, e_y at
        # round-off), no family can do better, and the others are not run
        laws = sorted(laws, key=lambda law: law != "canceller")
        # the start of each family: the canceller's command held (held), its -f at each step start
        # over the baseline (baseline), the canceller itself (canceller)
        x_c = np.asarray(traj_c["x"])
        starts = {"held": None, "baseline": (u_cancel + x_c @ K.T)[:n], "canceller": np.zeros((n, m))}
        sched = schedule_of(uncertainty, n, dt)
        stages = ["rms"] if cfg.objective == "rms" else ["rms", "peak"]  # the peak starts from the RMS optimum
        history: list[dict[str, Any]] = []
        solver_seconds = 0.0
        families: dict[str, float] = {}
        best: tuple[float, str, np.ndarray, dict[str, Any]] | None = None
        bar = tqdm(
            total=cfg.iterations * len(stages) * len(laws),
            desc=f"clairvoyant {uncertainty.name}",
            leave=False,
            disable=None,
        )  # shown on a terminal only
        for law in laws:
            fb = law != "held"
            a_start, v_start = a_init, starts[law]
            for objective in stages:
                cmds, info = optimal_inputs(
                    perfect,
                    sched,
                    (x0, x0, a0),
                    jnp.asarray(a0),
                    k0=0,
                    n_steps=n,
                    a_init=a_start,
                    fixed=np.broadcast_to(a0, (0 if fb else min(delay, n), m)),
                    objective=objective,
                    iterations=cfg.iterations,
                    tol=cfg.tolerance,
                    trust=cfg.trust,
                    feedback=K if fb else None,
                    cancel=law == "canceller",
                    v_init=v_start,
                    progress=lambda i, J: bar.update(1),
                )
                history += [{"law": law, "stage": objective, **h} for h in info["history"]]
                solver_seconds += info["solver_seconds"]
                a_start, v_start = info["applied"], cmds
            families[law] = float(info["value"])
            if best is None or info["value"] < best[0]:
                best = (float(info["value"]), law, cmds, info)
            if law == "canceller" and info["value"] <= (EXACT if cfg.objective == "rms" else np.sqrt(EXACT)):
                break
        bar.close()
        assert best is not None
        _, law, cmds, info = best
        info = {**info, "history": history, "solver_seconds": solver_seconds}
        if law == "held":
            arrivals = np.concatenate([cmds, cmds[-1:]])  # the last step's input reaches no sample
            commands = jnp.asarray(np.concatenate([arrivals[delay:], np.broadcast_to(arrivals[-1], (delay, m))]))
        else:
            commands = jnp.asarray(np.concatenate([cmds, cmds[-1:]]))
        player = ClairvoyantInputs(model.design, config=cfg, commands=commands, law=law)
        fn, runs = Simulator(model.design, [player], **kw).rollout_fn(
            uncertainty, duration=duration, keys=[key], record=("x", "x_m", "u"), x_p0=x_p0, u0=u0
        )
        report = self._verify(fn, runs, model, info["e_y"])
        e_c = self._output_error(traj_c)
        report.update({k: info[k] for k in ("objective", "value", "history", "solver_seconds")})
        report.update(
            {
                "law": law,
                "families": families,
                "laws_skipped": [x for x in cfg.laws if x not in laws],
                "laws_not_needed": [x for x in laws if x not in families],
            }
        )
        report.update(
            {
                "seconds": time.perf_counter() - t_start,
                "canceller_rms_e_y": float(np.sqrt(np.mean(e_c**2))),
                "canceller_peak_e_y": float(np.max(np.abs(e_c))),
            }
        )
        return (commands, jnp.asarray(LAWS.index(law))), report

    def _output_error(self, traj: Any) -> np.ndarray:
        """``e_y = C_p^T (x_p - x_m,p)`` of a trajectory's samples."""
        return (np.asarray(traj["x"]) - np.asarray(traj["x_m"]))[:, : self.n_p] @ self.C_p[:, 0]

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
            raise ConfigError(
                f"the clairvoyant optimum failed its check in the plain loop: rate excess "
                f"{excess_rate:.3g}, magnitude excess {excess_mag:.3g}, error mismatch {mismatch:.3g} "
                f"(peak error {scale:.3g})"
            )
        return {
            "verified": True,
            "rate_excess": excess_rate,
            "magnitude_excess": excess_mag,
            "error_mismatch": mismatch,
            "error_mismatch_relative": mismatch / scale,
        }


def _applied(act: Any, commands: np.ndarray, a0: Array, dt: float) -> np.ndarray:
    """The limiter's output for a command sequence (the actuator at each step start)."""

    def step(a: Array, u: Array) -> tuple[Array, Array]:
        a = act.sample(u, a, dt)[0]
        return a, a

    return np.asarray(jax.lax.scan(step, jnp.asarray(a0), jnp.asarray(commands))[1])
