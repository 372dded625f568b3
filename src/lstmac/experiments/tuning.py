"""Tuning searches for the peer controllers, on the training schedules only (``lstmac tune``).

Every peer is tuned as carefully as the paper's method, for each plant and comparison
setting, by an Optuna search (TPE sampler, seeded) over the space in :data:`SPACES`:

* the schedules are the plant's *training* schedule (``paper-train`` on the b747,
  ``wing-rock-train`` on wing rock) at the LSTM recipe's two training scales of the
  setting (:func:`tuning_scales`: 0.2 and 2 without limits, train.toml; 0.05 and 0.12 with
  the b747's limits, train_saturation.toml, since paper-train x 1 under the elevator
  limits defeats even the perfect-knowledge canceller), 60 s each, run seeds 0 and 1; never
  a test schedule, never the benchmark's generator;
* the objective is ``J = mean over the scales of (RMS e_y / RMS e_y,baseline + peak e_y /
  peak e_y,baseline) / 2``: the tracked output's error against the LQR baseline's on the
  same runs (lower is better); a run that diverges, or values with no design, score 1000;
* every trial is kept (its parameters, J, and the peak |du/dt| and errors on the larger
  training run), so
  the trade-off between error and actuator rate is visible, and the best parameters go
  into a TOML table ``[<plant>.<setting>.<kind>.<component>]`` that ``lstmac benchmark``
  reads (lstmac/config/presets/tuned.toml holds the values measured for docs/benchmark.md).

The ANN's rates F = G are also swept on a grid by :func:`gain_sweep` (the paper's claim
that raising them brings oscillation), which reports where oscillation starts and where
the loop goes unstable.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lstmac._errors import ConfigError, LstmacError
from lstmac._jax import jax
from lstmac.config.assembly import build
from lstmac.controllers.registry import config_for, model_kinds, parse_kind
from lstmac.core.budget import check_seed
from lstmac.core.metrics import shown
from lstmac.core.plant import LinearPlant
from lstmac.experiments.benchmark_result import METRICS
from lstmac.experiments.gain_sweep import (  # noqa: F401
    GainSweep,
    gain_sweep,
)
from lstmac.experiments.objective import (  # noqa: F401
    DIVERGED_J,
    GENERATOR_SCHEDULES,
    LIMITED_SCALES,
    OBJECTIVE_SCHEDULES,
    TRAIN_SCALES,
    TRAIN_SCHEDULES,
    Objective,
    check_objective_schedules,
    generator_schedules,
    tuning_objective,
    tuning_scales,
)
from lstmac.experiments.setup import (
    check_plant,
    check_setting,
    controller_config,
)
from lstmac.experiments.tuned import check_merge_target
from lstmac.store.model import load_model
from lstmac.store.runfolder import RunFolder

if TYPE_CHECKING:
    from lstmac.experiments.cluster import Cluster

__all__ = [
    "SPACES",
    "TRIALS_PER_DIMENSION",
    "trials_for",
    "TRAIN_SCHEDULES",
    "TuningResult",
    "tune",
    "gain_sweep",
    "GainSweep",
    "feature_sets",
    "TuningPlan",
    "plan_tuning",
    "tune_all",
    "tuned_from",
    "tuning_objective",
    "MAX_TRIALS",
    "TUNE_OUTPUTS",
]

#: trials per searched dimension when no trial count is given (at least 30 per dimension).
TRIALS_PER_DIMENSION = 30


def trials_for(kind: str, trials: int | None = None) -> int:
    """The trials of one kind's search: ``trials`` if given, else :data:`TRIALS_PER_DIMENSION` per
    searched dimension of :data:`SPACES`."""
    return int(trials) if trials is not None else TRIALS_PER_DIMENSION * len(SPACES[kind])


#: the most trials of one search (each is a batch of training runs).
MAX_TRIALS = 10_000

#: the files a tune folder holds (to recognise one written before manifests).
TUNE_OUTPUTS = ("tuned.toml", "trials_*.json", "report.md", "run.json")


def feature_sets(plant: LinearPlant) -> dict[str, list[str]]:
    """Candidate MRAC regressor features for a plant: none, every quadratic term, and (wing rock)
    the model's own structure, which is what the wing-rock literature gives its MRAC."""
    names = list(plant.state_names)
    quad = [f"{a}*{b}" for i, a in enumerate(names) for b in names[i:]]
    sets = {"linear": [], "quadratic": quad}
    if plant.name == "wing-rock":
        phi, p = names[0], names[1]
        sets["wing-rock"] = [f"abs({phi})*{p}", f"abs({p})*{p}", f"{phi}^3"]
    return sets


#: per controller kind: {component.parameter: (low, high)} searched log-uniformly, a list of choices
#: searched as a categorical, and "features" for the MRAC family (a categorical choice of
#: :func:`feature_sets`).
SPACES: dict[str, dict[str, Any]] = {
    # The upper ends stop where RK4 at dt = 0.01 still integrates the loop faithfully: beyond them
    # a search finds integration artefacts, not controllers.  On paper-train x 2 the ANN's peak error
    # at dt = 0.01 and 0.0025 agrees within 1 % up to F = G = 3000, 5 % at 1e4 and differs by 74 % at
    # 3e4; L1's filter at omega dt = 2.75 (omega = 275) is a discrete pole at 0.95, a 5 rad/s filter
    # in effect.  So the rates stop at 1e4 and omega at 100 (omega dt = 1).
    "ann": {"ann.F": (0.3, 1e4)},  # G = F (the paper raises both)
    "mrac": {"mrac.gamma": (0.1, 1e4), "features": "mrac"},
    # the data stack: FIFO or the singular-value-maximising selection, with or without the rank check
    "cl-mrac": {
        "cl-mrac.gamma": (0.1, 1e4),
        "cl-mrac.gamma_c": (1e-4, 300.0),
        "features": "cl-mrac",
        "cl-mrac.selection": ["fifo", "svd"],
        "cl-mrac.rank_check": [False, True],
    },
    "l1": {"l1.omega": (1.0, 100.0), "l1.predictor_input": ["commanded", "applied"]},
    # every setting that decides how fast and how far the network adapts: the outer rate, the inner
    # learning rate, the input scale and the projection bound (deep MRAC, Joshi and Chowdhary
    # 2019); the rate, the cell's share of it, its size, input scale and bound (Lb-LSTM).  The lower
    # ends of deep MRAC's bound and Lb-LSTM's gate gain were widened (from 1 and 0.01) where the b747
    # real-setting optima sat on them (1.08 and 0.0127, 2026-12-21); CL-MRAC's gamma_c (from 0.01) and
    # deep MRAC's learning rate (from 1e-5) where wing rock's sat on them (0.0104-0.011, 1.0-1.2e-5);
    # the input scales' upper ends (from 100) where the b747's ideal optima sat on them (95, 96)
    "deep-mrac": {
        "deep-mrac.gamma": (0.1, 1e4),
        "deep-mrac.learning_rate": (1e-7, 1e-2),
        "deep-mrac.input_scale": (0.1, 1e3),
        "deep-mrac.theta_max": (0.01, 1e3),
    },
    "lb-lstm": {
        "lb-lstm.gamma": (1.0, 1e4),
        "lb-lstm.gate_gain": (1e-4, 10.0),
        "lb-lstm.hidden_size": [4, 8, 16],
        "lb-lstm.input_scale": (1.0, 1e3),
        "lb-lstm.theta_max": (15.0, 500.0),
    },
    # the sampled-data flight-control peers: INDI's filter cut-off (kept under the step's Nyquist
    # frequency by space_for), the ESO's bandwidth (omega_o dt = 10 at the upper end: poles at e^-10,
    # the one-step residual in effect), the Kalman filter's noise intensities; each with the measured
    # or the modelled actuator position
    "indi": {
        "indi.cutoff": (1.0, 300.0),
        "indi.filter": [True, False],
        "indi.position": ["measured", "modelled"],
        "indi.hedging": [False, True],
    },
    "eso": {"eso.bandwidth": (1.0, 1e3), "eso.position": ["measured", "modelled"]},
    "kf-dob": {
        "kf-dob.process_noise": (1e-3, 1e3),
        "kf-dob.state_noise": (1e-6, 1e-1),
        "kf-dob.position": ["measured", "modelled"],
    },
}


#: the searched parameters that are rates (or a bandwidth): their upper ends, chosen at dt = 0.01
#: where RK4 still integrates the loop faithfully, scale with 0.01 / dt (:func:`space_for`)
RATE_PARAMETERS = (
    "ann.F",
    "mrac.gamma",
    "cl-mrac.gamma",
    "cl-mrac.gamma_c",
    "l1.omega",
    "deep-mrac.gamma",
    "lb-lstm.gamma",
    "indi.cutoff",
    "eso.bandwidth",
)
#: the searched frequencies of a discrete filter (rad/s): their upper ends stay below this share of the
#: step's Nyquist frequency pi / dt (a digital filter's cut-off must lie below it)
NYQUIST_PARAMETERS = ("indi.cutoff",)
NYQUIST_SHARE = 0.9
#: the step the ranges of :data:`SPACES` are chosen for
SPACE_DT = 0.01


def space_for(kind: str, dt: float = SPACE_DT) -> dict[str, Any]:
    """The search space of one kind at a step ``dt``: :data:`SPACES`, the upper ends of its rates
    (:data:`RATE_PARAMETERS`) times ``0.01 / dt`` (a loop's stiffness times the step is what RK4
    must keep small: at dt = 0.0025 the rates may go four times higher, to 4e4, and L1's bandwidth
    to 400 rad/s); a discrete filter's cut-off (:data:`NYQUIST_PARAMETERS`) stops at 0.9 of the Nyquist
    frequency pi / dt (INDI's 300 rad/s at dt = 0.01 becomes 283)."""
    if kind not in SPACES:
        raise ConfigError(f"no search space for {kind!r}; tunable kinds: {', '.join(SPACES)}")
    if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ConfigError(f"dt must be a positive number of seconds, got {dt!r}")
    factor = SPACE_DT / float(dt)
    out = {name: (rng[0], rng[1] * factor) if name in RATE_PARAMETERS else rng for name, rng in SPACES[kind].items()}
    for name in NYQUIST_PARAMETERS:
        if name in out:
            out[name] = (out[name][0], min(out[name][1], NYQUIST_SHARE * math.pi / float(dt)))
    return out


@dataclass
class TuningResult:
    """The trials and the best values of one kind, plant and setting."""

    kind: str
    plant: str
    setting: str
    best: dict[str, dict[str, Any]]
    best_value: float
    trials: list[dict[str, Any]]
    seconds: float
    schedule: str
    scales: tuple[float, ...] = TRAIN_SCALES
    key: str = "tuning"
    dt: float = SPACE_DT
    objective_schedules: str = "paper"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "plant": self.plant,
            "setting": self.setting,
            "best": self.best,
            "best_value": self.best_value,
            "seconds": self.seconds,
            "schedule": self.schedule,
            "scales": list(self.scales),
            "dt": self.dt,
            "objective_schedules": self.objective_schedules,
            "space": _space_json(self.kind, self.dt),
            "trials": self.trials,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> TuningResult:
        """A result back from :meth:`to_dict` (a trials file, or a resumed tune folder's unit)."""
        return cls(
            data["kind"],
            data["plant"],
            data["setting"],
            data["best"],
            float(data["best_value"]),
            list(data["trials"]),
            float(data["seconds"]),
            data["schedule"],
            tuple(data["scales"]),
            dt=float(data.get("dt", SPACE_DT)),
            objective_schedules=data.get("objective_schedules", "paper"),
        )

    def to_markdown(self) -> str:
        best = "; ".join(
            f"{comp}: " + ", ".join(f"{k} = {_short(v)}" for k, v in vals.items()) for comp, vals in self.best.items()
        )
        at = "" if self.dt == SPACE_DT else f" at dt = {self.dt:g} s"
        scales = f" x {', '.join(f'{s:g}' for s in self.scales)}" if self.scales else ""
        return (
            f"- `{self.kind}` ({self.plant}, {self.setting}{at}): {len(self.trials)} trials on {self.schedule}"
            f"{scales} in {self.seconds:.0f} s; best J = {self.best_value:.3f} "
            f"with {best}"
        )


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, list):
        return "[" + ", ".join(map(str, v)) + "]" if v else "[] (linear)"
    return str(v)


def _tables(kind: str, params: Mapping[str, Any], plant: Any) -> dict[str, dict[str, Any]]:
    tables: dict[str, dict[str, Any]] = {}
    for name, value in params.items():
        if name == "features":
            comp = SPACES[kind]["features"]
            tables.setdefault(comp, {})["features"] = feature_sets(plant)[value]
            continue
        comp, _, par = name.partition(".")
        tables.setdefault(comp, {})[par] = value if isinstance(value, (bool, str, int)) else float(value)
        if kind == "ann" and par == "F":
            tables[comp]["G"] = float(value)
    return tables


def _suggest(trial: Any, space: Mapping[str, Any], feats: Mapping[str, list[str]]) -> dict[str, Any]:
    """One trial's values, drawn by the sampler from the search space."""
    params: dict[str, Any] = {}
    for name, rng in space.items():
        if name == "features":
            params[name] = trial.suggest_categorical("features", list(feats))
        elif isinstance(rng, list):
            params[name] = trial.suggest_categorical(name, rng)
        else:
            params[name] = trial.suggest_float(name, rng[0], rng[1], log=True)
    return params


def _record(params: Mapping[str, Any], value: float, met: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """A trial as the trials file keeps it: its values, J and the largest scale's metrics."""
    if "error" in met:
        return {"params": dict(params), "J": value, "error": met["error"]}
    return {
        "params": dict(params),
        "J": value,
        **{f"{k}_large": float(met[k][-1]) for k in (shown(m, met) for m in METRICS)},
    }


def _journal(path: str) -> Any:
    """An Optuna storage in a journal file that every worker opens (a shared file system)."""
    optuna = _optuna()
    return optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(path)))


def _complete(study: Any) -> list[Any]:
    optuna = _optuna()
    return sorted(
        (t for t in study.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE),
        key=lambda t: t.number,
    )


def tune_worker(
    storage: str,
    name: str,
    kind: str,
    plant: str,
    setting: str,
    dt: float,
    duration: float,
    models: Mapping[str, str] | None,
    schedules: str,
    trials: int,
    seed: int,
    cache: str | None = None,
) -> int:
    """The task of one cluster worker in a distributed search: trials of the shared study ``name`` in
    the journal file ``storage`` until ``trials`` are complete (TPE with the constant liar, seeded per
    worker).  ``cache``: a compilation cache the workers share (a loop of one structure, a feature
    set say, compiled once for all of them).  Returns how many trials this worker completed."""
    from lstmac._jax import enable_compilation_cache

    if cache:
        enable_compilation_cache(cache)
    optuna = _optuna()
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    study = optuna.load_study(
        study_name=name, storage=_journal(storage), sampler=optuna.samplers.TPESampler(seed=seed, constant_liar=True)
    )
    obj = Objective(plant, kind, setting, dt=dt, models=models, duration=duration, schedules=schedules)
    space = space_for(kind, dt)
    feats = feature_sets(obj.pl)
    mine = 0

    def objective(trial: Any) -> float:
        params = _suggest(trial, space, feats)
        value, met = obj.evaluate(_tables(kind, params, obj.pl))
        trial.set_user_attr("record", _record(params, value, met))
        return value

    while len(_complete(study)) < trials:
        study.optimize(objective, n_trials=1)
        mine += 1
    jax.clear_caches()
    return mine


def _tune_on(
    cluster: Cluster,
    storage: str | Path | None,
    *,
    kind: str,
    plant: str,
    setting: str,
    trials: int,
    seed: int,
    dt: float,
    duration: float,
    models: Mapping[str, str] | None,
    schedules: str,
    first: Sequence[Mapping[str, Any]],
    progress: Callable[[int, int, float], None] | None,
) -> list[dict]:
    """A search whose trials run on a cluster's workers, over a shared journal storage: the first
    ``trials`` complete trials (by number; a worker may finish one more in flight), as records."""
    import tempfile

    optuna = _optuna()
    tmp = None
    if storage is None:
        tmp = tempfile.TemporaryDirectory(prefix="lstmac-tune-")
        storage = Path(tmp.name) / "study.journal"
    storage = Path(storage)
    storage.parent.mkdir(parents=True, exist_ok=True)
    if storage.exists():  # an unfinished search of an interrupted tune starts over
        storage.unlink()
    name = f"{plant}-{setting}-{kind}"
    try:
        study = optuna.create_study(
            study_name=name,
            storage=_journal(str(storage)),
            direction="minimize",
            sampler=optuna.samplers.TPESampler(seed=seed),
        )
        for params in first:
            study.enqueue_trial(dict(params))
        n = max(1, min(cluster.n_workers, trials))

        def poll() -> None:
            if progress is not None:
                done = _complete(study)
                if done:
                    progress(min(len(done), trials), trials, min(t.value for t in done[:trials]))

        cache = str(storage.parent / "jax-cache")
        cluster.map(
            tune_worker,
            [
                (
                    str(storage),
                    name,
                    kind,
                    plant,
                    setting,
                    dt,
                    duration,
                    dict(models or {}),
                    schedules,
                    trials,
                    seed + 1 + i,
                    cache,
                )
                for i in range(n)
            ],
            keys=[f"tune-{name}-{i}" for i in range(n)],
            poll=poll,
        )
        poll()
        return [t.user_attrs["record"] for t in _complete(study)[:trials]]
    finally:
        if tmp is not None:
            tmp.cleanup()


def tune(
    kind: str,
    *,
    plant: str = "b747",
    setting: str = "limits",
    trials: int = 24,
    seed: int = 0,
    dt: float = 0.01,
    duration: float = 60.0,
    models: Mapping[str, str] | None = None,
    schedules: str = "paper",
    starts: Sequence[Mapping[str, Any]] = (),
    progress: Callable[[int, int, float], None] | None = None,
    cluster: Cluster | None = None,
    storage: str | Path | None = None,
) -> TuningResult:
    """Search one kind's config values on the training schedules (see the module docstring).

    Arguments:
        kind: a kind of :data:`SPACES`.
        plant, setting: the plant preset and the comparison setting.
        trials: Optuna trials (the first is the kind's defaults).
        seed: the sampler's seed.
        dt, duration: the step and each run's length (s).
        models: ``{component kind: model folder}`` of a learned kind.
        schedules: ``paper`` (the plant's training schedule at the setting's two training scales)
            or ``generator`` (:data:`GENERATOR_SCHEDULES` schedules of the Monte Carlo generator's
            train split, the distribution of its test split, where the baseline and the canceller
            hold: :func:`generator_schedules`).
        starts: parameter sets (the search's names, e.g. ``{"l1.omega": 20.0, ...}``) tried first,
            before the defaults: an earlier search's best, so that a search over widened ranges
            never ends above it.
        progress: called with ``(trial, trials, best J so far)``.
        cluster: an open :class:`lstmac.experiments.cluster.Cluster`: the trials run on its workers, which share
            one Optuna study in a journal file (``storage``; default a temporary file), each with a
            TPE sampler seeded ``seed + 1 + worker`` and the constant liar; the same budget (the
            first ``trials`` complete trials), not the same trials as a search in one process.
        storage: the journal file of a cluster search (on a file system every worker sees).

    Returns:
        A :class:`TuningResult`.
    """
    optuna = _optuna()
    if kind not in SPACES:
        raise ConfigError(f"no search space for {kind!r}; tunable kinds: {', '.join(SPACES)}")
    if isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or not 1 <= trials <= MAX_TRIALS:
        raise ConfigError(f"trials must be an integer from 1 to {MAX_TRIALS}, got {trials!r}")
    seed = check_seed(seed, "the sampler's seed")
    check_plant(plant)
    check_setting(setting)
    t0 = time.perf_counter()
    obj = Objective(plant, kind, setting, dt=dt, models=models, duration=duration, schedules=schedules)
    space = space_for(kind, dt)
    feats = feature_sets(obj.pl)
    records: list[dict[str, Any]] = []
    defaults = _defaults(kind, feats, space)
    first = [*starts, *([defaults] if defaults else [])]
    if cluster is not None:
        records = _tune_on(
            cluster,
            storage,
            kind=kind,
            plant=plant,
            setting=setting,
            trials=trials,
            seed=seed,
            dt=dt,
            duration=duration,
            models=models,
            schedules=schedules,
            first=first,
            progress=progress,
        )
        _check_designs(kind, records)
        best_rec = min(records, key=lambda r: r["J"])
        return TuningResult(
            kind,
            plant,
            setting,
            _tables(kind, best_rec["params"], obj.pl),
            float(best_rec["J"]),
            records,
            time.perf_counter() - t0,
            obj.schedule,
            obj.scales,
            dt=float(dt),
            objective_schedules=schedules,
        )

    def objective(trial: Any) -> float:
        params = _suggest(trial, space, feats)
        value, met = obj.evaluate(_tables(kind, params, obj.pl))
        records.append(_record(params, value, met))
        if progress is not None:
            progress(len(records), trials, min(r["J"] for r in records))
        return value

    # Optuna logs each study at INFO and a failed trial (an error, or Ctrl-C) with its whole traceback
    # at WARNING: the error itself reaches the caller, reported once (the CLI: in one line)
    level = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.ERROR)
    try:
        study = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed))
        for start in first:  # an earlier best first (a search run again over wider ranges), the defaults
            study.enqueue_trial(dict(start))
        study.optimize(objective, n_trials=trials)
    finally:
        optuna.logging.set_verbosity(level)
    _check_designs(kind, records)
    best = _tables(kind, study.best_params, obj.pl)
    return TuningResult(
        kind,
        plant,
        setting,
        best,
        float(study.best_value),
        records,
        time.perf_counter() - t0,
        obj.schedule,
        obj.scales,
        dt=float(dt),
        objective_schedules=schedules,
    )


def _check_designs(kind: str, records: Sequence[Mapping[str, Any]]) -> None:
    """A search in which no trial's values gave a design is an error, not a result (its first reason)."""
    if records and all("error" in r for r in records):
        raise ConfigError(f"no trial of the {kind} search built a controller; the first: {records[0]['error']}")


def _optuna() -> Any:
    """Optuna, an optional dependency (the ``tune`` extra): imported by the searches only, so that
    the rest of lstmac (and its command line) neither needs it nor waits for it to load."""
    try:
        import optuna  # noqa: PLC0415 - optional extra
    except ImportError:
        raise ConfigError("tuning needs Optuna: pip install 'lstmac[tune]'") from None
    return optuna


def _defaults(kind: str, feats: Mapping[str, list[str]], space: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The kind's default values as a first trial (clipped into the space)."""
    out: dict[str, Any] = {}
    for name, rng in (SPACES[kind] if space is None else space).items():
        if name == "features":
            out[name] = "linear"
            continue
        comp, _, par = name.partition(".")
        value = getattr(config_for(comp), par)
        if isinstance(rng, list):  # a categorical: its default when it is a choice
            out[name] = value if value in rng else rng[0]
        elif isinstance(value, (int, float)):
            out[name] = float(min(max(value, rng[0]), rng[1]))
    return out


# ------------------------------------------------------------------ the job
@dataclass
class TuningPlan:
    """A checked set of searches (:func:`plan_tuning`): every kind in every setting of one plant."""

    plant: str
    settings: list[str]
    kinds: list[str]
    trials: int | None
    seed: int
    dt: float = 0.01
    duration: float = 60.0
    models: dict[str, str] = field(default_factory=dict)
    model_digests: dict[str, str] = field(default_factory=dict)
    schedules: str = "paper"

    def identity(self) -> dict[str, Any]:
        """Every input that decides the searches (a run folder refuses another tune's)."""
        extra = {} if self.schedules == "paper" else {"schedules": self.schedules}  # earlier folders stay valid
        return {
            "plant": self.plant,
            "settings": self.settings,
            "kinds": self.kinds,
            "trials": self.trials,
            "seed": self.seed,
            "dt": self.dt,
            "duration": self.duration,
            **extra,
            "models": {
                k: {"path": str(v), "weights_sha256": self.model_digests.get(k)} for k, v in self.models.items()
            },
        }

    def units(self) -> list[tuple[str, str]]:
        return [(s, k) for s in self.settings for k in self.kinds]


def plan_tuning(
    *,
    kinds: Sequence[str],
    plant: str = "b747",
    settings: Sequence[str] = ("limits",),
    trials: int | None = None,
    seed: int = 0,
    models: Mapping[str, str] | None = None,
    merge_into: str | None = None,
    dt: float = 0.01,
    duration: float = 60.0,
    schedules: str = "paper",
) -> TuningPlan:
    """Check every input of a set of searches before any work (see :class:`TuningPlan`).

    Raises:
        ConfigError: an unknown plant or setting, a kind without a search space or named twice, a
            trial count or seed out of range, a model no kind uses or that does not load, or a
            ``merge_into`` target that is a folder or not a file of tuned tables.
    """
    _optuna()
    check_plant(plant)
    if plant not in TRAIN_SCHEDULES:
        raise ConfigError(f"no training schedule is known for plant {plant!r}; known: {', '.join(TRAIN_SCHEDULES)}")
    settings = [check_setting(s) for s in settings]
    kinds = [str(k) for k in kinds]
    if not kinds:
        raise ConfigError("no controller kinds to tune")
    bad = [k for k in kinds if k not in SPACES]
    if bad:
        raise ConfigError(f"no search space for {', '.join(bad)}; tunable kinds: {', '.join(SPACES)}")
    dup = sorted({k for k in kinds if kinds.count(k) > 1})
    if dup or len(set(settings)) != len(settings):
        raise ConfigError(f"the kinds or settings name {', '.join(dup) or 'a setting'} twice")
    if trials is not None and (
        isinstance(trials, bool) or not isinstance(trials, (int, np.integer)) or not 1 <= trials <= MAX_TRIALS
    ):
        raise ConfigError(f"--trials must be an integer from 1 to {MAX_TRIALS}, got {trials!r}")
    seed = check_seed(seed, "the sampler's seed")
    check_objective_schedules(schedules)
    models = dict(models or {})
    bad = [k for k in models if k not in model_kinds()]
    if bad:
        raise ConfigError(
            f"models are given for {', '.join(bad)}, which are not kinds that run a trained model; "
            f"those are: {', '.join(model_kinds())}"
        )
    used = {comp for k in kinds for comp in parse_kind(k)}
    unused = [k for k in models if k not in used]
    if unused:
        raise ConfigError(
            f"--model {', '.join(f'{k}={models[k]}' for k in unused)}: none of the kinds to tune "
            f"({', '.join(kinds)}) uses a {'/'.join(unused)} model"
        )
    if merge_into is not None:
        check_merge_target(merge_into)
    digests = {}
    for k, path in models.items():
        try:
            digests[k] = str(load_model(path).meta.get("weights_sha256"))
        except LstmacError as exc:
            raise ConfigError(f"--model {k}={path}: {exc}") from None
    for s in settings:  # each search's controller, with its defaults, builds
        for k in kinds:
            build(controller_config(plant, k, s, models=models, dt=dt))
    return TuningPlan(
        plant,
        settings,
        kinds,
        None if trials is None else int(trials),
        seed,
        float(dt),
        float(duration),
        models,
        digests,
        schedules,
    )


def tune_all(
    plan: TuningPlan,
    *,
    folder: RunFolder | None = None,
    progress: Callable[[str, str, int, int, float], None] | None = None,
    cluster: Cluster | None = None,
) -> list[TuningResult]:
    """Run every search of a plan, setting by setting and kind by kind.

    With a ``folder``, each finished search is saved there as a unit (``<setting>/<kind>``) the
    moment it finishes, and a resumed folder's finished searches are taken back instead of run
    again (a search is deterministic: the sampler is seeded, so a search that was cut short and
    is run again gives the same trials).

    Arguments:
        plan: from :func:`plan_tuning`.
        folder: an open :class:`~lstmac.store.runfolder.RunFolder`, or None.
        progress: called with ``(setting, kind, trial, trials, best J so far)``.
        cluster: an open :class:`lstmac.experiments.cluster.Cluster` to run each search's trials on (its study's
            journal in ``folder/optuna/``).
    """
    out = []
    for setting, kind in plan.units():
        unit = f"{setting}/{kind}"
        data = None if folder is None else folder.unit(unit)
        # a search whose optimum sat on an end of a range that was widened since runs again (one
        # saved before the ranges were recorded is taken back as it is), started from its best
        if data is not None and not widened_at_its_optimum(data, kind, plan.dt):
            out.append(TuningResult.from_dict(data))
            continue
        starts = [] if data is None else [min(data["trials"], key=lambda t: t["J"])["params"]]

        def step(i: int, n: int, best: float, setting: str = setting, kind: str = kind) -> None:
            if progress is not None:
                progress(setting, kind, i, n, best)

        res = tune(
            kind,
            plant=plan.plant,
            setting=setting,
            trials=trials_for(kind, plan.trials),
            seed=plan.seed,
            dt=plan.dt,
            duration=plan.duration,
            models=plan.models,
            schedules=plan.schedules,
            starts=starts,
            progress=step,
            cluster=cluster,
            storage=None
            if folder is None or cluster is None
            else Path(folder.path) / "optuna" / f"{setting}-{kind}.journal",
        )
        if folder is not None:
            folder.save_unit(unit, res.to_dict())
        out.append(res)
        # each search compiles its own loops; a tune of every kind in three settings kept them all
        # and ran out of memory (24 GB, wing rock, 2026-12-21): drop them once a search is done
        jax.clear_caches()
    return out


#: an optimum this close to an end of its range (in log10) sits on it
ON_END = 0.1


def widened_at_its_optimum(saved: Mapping[str, Any], kind: str, dt: float) -> bool:
    """Whether a saved search (a trials file's dict) must run again: a range of :func:`space_for`
    now reaches past an end its best value sat on (within :data:`ON_END` decades), or a dimension
    or a list of choices changed.  Widened where the optimum lay inside, the old search stands."""
    old, new = saved.get("space"), _space_json(kind, dt)
    if old is None or old == new:
        return False
    for name, rng in new.items():
        was = old.get(name)
        if was == rng:
            continue
        if not (
            isinstance(was, list)
            and isinstance(rng, list)
            and len(was) == len(rng) == 2
            and all(isinstance(v, (int, float)) for v in (*was, *rng))
        ):
            return True  # a new dimension, or other choices
        comp, _, par = name.partition(".")
        value = saved.get("best", {}).get(comp, {}).get(par)
        if not isinstance(value, (int, float)) or value <= 0:
            return True
        if rng[0] < was[0] and math.log10(value / was[0]) < ON_END:
            return True
        if rng[1] > was[1] and math.log10(was[1] / value) < ON_END:
            return True
    return False


def _space_json(kind: str, dt: float) -> dict[str, Any]:
    """A kind's space at ``dt`` as it is saved with a search (tuples as lists)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in space_for(kind, dt).items()}


def tuned_from(results: Sequence[TuningResult]) -> dict[str, Any]:
    """The tuned tables ``{plant: {setting: {kind: best}}}`` of a set of searches."""
    tuned: dict[str, Any] = {}
    for res in results:
        tuned.setdefault(res.plant, {}).setdefault(res.setting, {})[res.kind] = res.best
    return tuned
