"""The tuning objective: the J a search minimises, the peak and RMS of e_y over the training
schedules (the paper's f_train at two scales, or the generator's train split), a diverged run
scoring :data:`~lstmac.experiments.tuning.DIVERGED_J`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import jax
from lstmac.config.assembly import build
from lstmac.core.metrics import shown
from lstmac.core.simulator import Simulator, execute
from lstmac.core.uncertainty import get_uncertainty
from lstmac.experiments.gain_sweep import (  # noqa: F401
    GainSweep,
    gain_sweep,
)
from lstmac.experiments.setup import (
    METRIC_SIGNALS,
    check_setting,
    controller_config,
    run_metrics,
)

#: the plant's training schedule (the LSTM's, and the tuning searches').
TRAIN_SCHEDULES = {"b747": "paper-train", "wing-rock": "wing-rock-train"}
TRAIN_SCALES = (0.2, 2.0)
#: (plant, setting) -> training scales where they differ from TRAIN_SCALES.
LIMITED_SCALES = {
    ("b747", "limits"): (0.05, 0.12),
    ("b747", "real"): (0.05, 0.12),
    # wing-rock-train x 1 under the aileron limits defeats the perfect-knowledge canceller too
    ("wing-rock", "limits"): (0.2, 0.5),
    ("wing-rock", "real"): (0.2, 0.5),
}


def tuning_scales(plant: str, setting: str) -> tuple[float, ...]:
    """The training scales a plant and setting are tuned on (the LSTM recipe's)."""
    return LIMITED_SCALES.get((plant, setting), TRAIN_SCALES)


#: the objective of a trial that diverged, or whose values give the controller no design
DIVERGED_J = 1000.0

#: the objective's schedules: the plant's training schedule at two scales (``paper``), or random
#: schedules of the Monte Carlo generator's train split (``generator``), the test split's distribution
OBJECTIVE_SCHEDULES = ("paper", "generator")
#: schedules of the generator's train split in the ``generator`` objective
GENERATOR_SCHEDULES = 8


def check_objective_schedules(schedules: str) -> str:
    if schedules not in OBJECTIVE_SCHEDULES:
        raise ConfigError(
            f"the objective's schedules must be one of {', '.join(OBJECTIVE_SCHEDULES)}, got {schedules!r}"
        )
    return schedules


def generator_schedules(
    base: Any, setting: str, *, duration: float, dt: float, n: int = GENERATOR_SCHEDULES
) -> tuple[list[Any], list[int]]:
    """The first ``n`` schedules of the generator's train split (seed 0) on which the LQR baseline and
    the perfect-knowledge canceller both hold in ``setting`` (a schedule that defeats the canceller
    tells the search nothing: every peer diverges there, and J would be 1000 whatever the values).

    Returns:
        The schedules and their indices in the split.
    """
    from lstmac.bounds.oracle import Oracle
    from lstmac.core.generator import ScheduleGenerator

    gen = ScheduleGenerator(base.design, base.reference, duration=duration)
    oracle = Simulator(
        base.design,
        [Oracle()],
        actuator=base.actuator,
        reference=base.reference,
        dt=dt,
        sensors=base.simulator.sensors,
        sampling=base.simulator.sampling,
    )
    drawn, chosen_idx = 0, []
    for _ in range(5):  # candidates in batches of 2 n (each batch compiles once per loop)
        cands = [gen.schedule(i, seed=0, split="train") for i in range(drawn, drawn + 2 * n)]
        ok = np.ones(len(cands), dtype=bool)
        for sim in (base.simulator, oracle):
            fn, runs = sim.rollout_fn(
                cands, duration=duration, seeds=list(range(drawn, drawn + len(cands))), record=("x",)
            )
            ok &= np.ravel(np.asarray(execute(fn, runs).diverged_step)) < 0
        chosen_idx += [drawn + int(j) for j in np.flatnonzero(ok)]
        drawn += len(cands)
        if len(chosen_idx) >= n:
            idx = chosen_idx[:n]
            return [gen.schedule(i, seed=0, split="train") for i in idx], idx
    raise ConfigError(
        f"fewer than {n} of the generator's first {drawn} train schedules hold for the baseline and "
        f"the canceller in the {setting} setting"
    )


class Objective:
    """Runs one kind on the training schedules; reuses the compiled loop across trials."""

    def __init__(
        self,
        plant: str,
        kind: str,
        setting: str,
        *,
        dt: float,
        models: Mapping[str, str] | None,
        duration: float,
        schedules: str = "paper",
    ) -> None:
        self.plant, self.kind, self.setting, self.dt, self.models = plant, kind, setting, dt, models
        base = build(controller_config(plant, "baseline", setting, dt=dt))
        pl = base.plant
        if plant not in TRAIN_SCHEDULES:
            raise ConfigError(f"no training schedule is known for plant {plant!r}; known: {', '.join(TRAIN_SCHEDULES)}")
        check_objective_schedules(schedules)
        if schedules == "paper":
            self.schedule = TRAIN_SCHEDULES[plant]
            train = get_uncertainty(self.schedule, pl.state_names, m=pl.m)
            self.scales = tuning_scales(plant, setting)
            self.uncs = [train.with_scale(s) for s in self.scales]
        else:
            self.uncs, idx = generator_schedules(base, setting, duration=duration, dt=dt)
            self.schedule = f"the generator's train split (schedules {', '.join(map(str, idx))})"
            self.scales = ()
        self.duration = duration
        self.pl = pl
        self.design = base.design
        self.base_metrics = self._run(base)
        bm = self.base_metrics
        # the ratios are taken in the units the tables show (the same bits as the tables' numbers)
        self.rms, self.peak = shown("rms_e_y", bm), shown("peak_e_y", bm)
        if not (np.all(np.isfinite(bm[self.rms])) and np.all(bm[self.rms] > 0) and np.all(bm[self.peak] > 0)):
            raise ConfigError(
                f"the LQR baseline diverged (or is exact) on {self.schedule}"
                + "".join(f" x {', '.join(f'{s:g}' for s in self.scales)}" for _ in self.scales[:1])
                + f" in the {setting} setting: the objective is relative to it, so these tuning "
                "schedules cannot be used"
            )
        self._fns: dict[Any, Any] = {}

    def _run(self, exp: Any, fn_runs: Any = None) -> dict[str, np.ndarray]:
        if fn_runs is None:
            fn_runs = exp.simulator.rollout_fn(
                self.uncs, duration=self.duration, seeds=list(range(len(self.uncs))), record=METRIC_SIGNALS
            )
        fn, runs = fn_runs
        traj = execute(fn, runs, exp.components if exp.components else None)
        sig, _ = traj.to_numpy()
        return run_metrics(sig, traj.diverged_step, design=self.design, dt=self.dt)

    def evaluate(self, tables: Mapping[str, Mapping[str, Any]]) -> tuple[float, dict[str, np.ndarray]]:
        cfg = controller_config(
            self.plant, self.kind, self.setting, tuned={self.kind: tables}, models=self.models, dt=self.dt
        )
        try:
            exp = build(cfg)
        except ConfigError as exc:
            # values for which the controller has no design (kf-dob's Riccati equation unsolved, a gain
            # that is not finite) score as a diverged run, and the trial says why: one corner of the
            # space does not end a search
            return DIVERGED_J, {"error": str(exc)}
        # one compiled loop per structure (the components' tree with its static fields, and every
        # leaf's shape: a feature set, a network size, L1's predictor input...); trials swap the values
        struct = (
            jax.tree_util.tree_structure(exp.components),
            tuple((np.shape(leaf), np.asarray(leaf).dtype.str) for leaf in jax.tree_util.tree_leaves(exp.components)),
        )
        if struct not in self._fns:
            self._fns[struct] = exp.simulator.rollout_fn(
                self.uncs, duration=self.duration, seeds=list(range(len(self.uncs))), record=METRIC_SIGNALS
            )
        met = self._run(exp, self._fns[struct])
        if np.any(met["diverged"] > 0):
            return DIVERGED_J, met
        b = self.base_metrics
        j = 0.5 * (met[self.rms] / b[self.rms] + met[self.peak] / b[self.peak])
        return float(np.mean(j)), met


def tuning_objective(
    kind: str,
    tables: Mapping[str, Mapping[str, Any]],
    *,
    plant: str = "b747",
    setting: str = "limits",
    dt: float = 0.01,
    duration: float = 60.0,
    models: Mapping[str, str] | None = None,
    schedules: str = "paper",
) -> float:
    """The search's objective J for one set of values (lower is better; 1000 for a diverged run): how
    a table found elsewhere (an earlier tune) scores against a search's best.

    Arguments:
        kind: the controller kind.
        tables: ``{component kind: values}``, as in tuned.toml.
        plant, setting, dt, duration, models, schedules: as for :func:`tune`.
    """
    return Objective(
        plant, kind, check_setting(setting), dt=dt, models=models, duration=duration, schedules=schedules
    ).evaluate(tables)[0]
