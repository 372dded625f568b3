"""Sweeps: a grid (or a random draw) of config values over seeds, each cell trained and evaluated,
on a Dask cluster (:class:`lstmac.experiments.cluster.Cluster`).

A sweep file (TOML) names a base config, the axes, the seeds and what each cell evaluates::

    plant = "b747"
    setting = "ideal"                 # the setting the cells train and run in
    controller = "ann+lstm"           # the kind evaluated; one with a network (lstm, gru) is trained first
    seeds = [0, 1]
    mode = "grid"                     # or "random": `samples` points drawn from the ranges
    [set]                             # every cell
    "train.episodes" = 20
    [axes]
    "train.hidden_size" = [8, 16]
    "train.lr" = [0.001, 0.003]       # random mode: {low = 1e-4, high = 1e-2, log = true}
    [[evaluate]]
    kind = "paper-test"               # a preset schedule at `scale`
    scale = 1.0
    [[evaluate]]
    kind = "benchmark"                # the Monte Carlo benchmark's test split, `n` schedules
    n = 20

Axis and ``set`` keys are dotted config keys (``train.hidden_size``, ``controller.ann.F``,
``controller.cl-mrac.gamma``...), or ``setting`` and ``controller`` themselves.  The base config
(``base``: an experiment preset or a TOML file beside the sweep file) defaults to the plant's
training preset of the setting.

Each cell is a normal run folder, ``OUT/cells/<name>/``: ``train/`` (the training run, with its
resolved config, seed, package version and git revision, and its checkpoints), ``cell.json`` (what
the cell is) and ``result.json`` (its metrics, written atomically last: a cell is finished when it
is there).  A restarted sweep skips the finished cells and resumes the others from their
checkpoints, so a worker that dies in the middle of a cell costs only the episodes since its last
checkpoint, and the sweep's numbers are those of an undisturbed one.

The cells share one compilation cache, ``OUT/jax-cache/`` (:func:`lstmac._jax.enable_compilation_cache`):
a cell whose loops have the shapes of one compiled before reads them instead of compiling them
again (the same numbers; ``LSTMAC_NO_COMPILATION_CACHE=1`` turns it off).
"""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import Field, ValidationError, field_validator, model_validator

from lstmac._errors import ConfigError, LstmacError
from lstmac._strict import StrictModel, format_errors
from lstmac.config.schema import TRAIN_COMMANDS
from lstmac.config.settings import SETTINGS
from lstmac.controllers.registry import config_for, model_kinds, parse_kind
from lstmac.core.budget import MAX_SEED
from lstmac.store.io import atomic_write_text, read_json, run_metadata, to_jsonable, write_json

if TYPE_CHECKING:
    import pandas as pd

    from lstmac.experiments.cluster import Cluster

__all__ = [
    "SweepSpec",
    "SweepCell",
    "SweepResult",
    "MAX_CELLS",
    "cell_count",
    "load_sweep",
    "sweep_cells",
    "run_cell",
    "run_sweep",
]

#: plant -> its test schedule (the evaluation ``paper-test``)
TEST_SCHEDULES = {"b747": "paper-test", "wing-rock": "wing-rock-test"}
#: the metrics each evaluation records, each under the name of the units it is shown in (``peak_e_y_deg``:
#: degrees per second for the b747; a bare name: SI)
CELL_METRICS = ("peak_e_y", "rms_e_y", "total_variation_u")


def upgrade_cell(result: dict[str, Any], plant: str) -> dict[str, Any]:
    """A finished cell's result as it is read back: one written under the metric names before one set of
    names (``peak_e_y`` in degrees, ``tv_u``) under the names now (``peak_e_y_deg``,
    ``total_variation_u_deg``: the same numbers), so that a resumed sweep's cells share their columns."""
    from lstmac.core.plant import get_plant
    from lstmac.core.units import is_angle
    from lstmac.experiments.benchmark_result import OLD_NAMES

    metrics = result.get("metrics")
    if not isinstance(metrics, dict) or not any(
        isinstance(m, dict) and any(k.startswith("tv_u") for k in m) for m in metrics.values()
    ):
        return result
    try:
        pl = get_plant(plant)
        out_unit = pl.state_units[int(np.argmax(np.abs(pl.C_p[:, 0])))]
        angle = {"peak_e_y": is_angle(out_unit), "rms_e_y": is_angle(out_unit), "tv_u": is_angle(pl.input_units[0])}
    except LstmacError:  # a plant no longer known: its cells keep their numbers under the bare names
        angle = {}

    def rename(key: str) -> str:
        for name in ("peak_e_y", "rms_e_y", "tv_u"):
            if key == name or key.startswith(f"{name}_"):
                new = OLD_NAMES.get(name, name) + ("_deg" if angle.get(name) else "")
                return new + key[len(name) :]
        return key

    upgraded = {ev: {rename(k): v for k, v in m.items()} if isinstance(m, dict) else m for ev, m in metrics.items()}
    return {**result, "metrics": upgraded}


class AxisRange(StrictModel):
    """A random axis: values drawn between ``low`` and ``high`` (log-uniform with ``log``)."""

    low: float
    high: float
    log: bool = False
    integer: bool = False

    @model_validator(mode="after")
    def _order(self) -> AxisRange:
        if not self.low < self.high:
            raise ValueError(f"low ({self.low}) must be below high ({self.high})")
        if self.log and self.low <= 0:
            raise ValueError("a log axis needs low > 0")
        return self


class Evaluation(StrictModel):
    """What a cell is evaluated on."""

    kind: Literal["paper-test", "schedule", "benchmark"] = Field(
        description="paper-test (the plant's test schedule), schedule (a preset by name) or benchmark (the "
        "Monte Carlo generator's test split)"
    )
    schedule: str | None = Field(None, description="the preset schedule of kind = schedule")
    scale: float = Field(1.0, description="the preset schedule's scale")
    n: int = Field(20, ge=1, le=10_000, description="benchmark: how many test schedules")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="benchmark: the generator's seed")
    duration: float | None = Field(
        None, gt=0, description="seconds (default: the schedule's length; 60 s for benchmark)"
    )
    setting: Literal["ideal", "limits", "real"] | None = Field(None, description="default: the cell's setting")

    @property
    def name(self) -> str:
        if self.kind == "benchmark":
            return f"benchmark{self.n}" + (f"-{self.setting}" if self.setting else "")
        sched = self.schedule or "paper-test"
        return f"{sched}-x{self.scale:g}" + (f"-{self.setting}" if self.setting else "")


class SweepSpec(StrictModel):
    """A sweep file, validated (see the module docstring)."""

    plant: str = "b747"
    setting: Literal["ideal", "limits", "real"] = "ideal"
    controller: str = "ann+lstm"
    base: str | None = Field(
        None, description="experiment preset or TOML file (default: the plant's training preset of the setting)"
    )
    seeds: list[int] = Field(default_factory=lambda: [0])
    mode: Literal["grid", "random"] = "grid"
    samples: int = Field(8, ge=1, le=100_000, description="random mode: points drawn")
    sample_seed: int = Field(0, ge=0, le=MAX_SEED)
    set: dict[str, Any] = Field(default_factory=dict)
    axes: dict[str, list[Any] | AxisRange] = Field(default_factory=dict)
    evaluate: list[Evaluation] = Field(
        default_factory=lambda: [Evaluation(kind="paper-test")],
        min_length=1,
        description="what each cell is evaluated on (at least one; default the plant's test schedule)",
    )

    @model_validator(mode="before")
    @classmethod
    def _quoted(cls, data: Any) -> Any:
        """A dotted key written bare (``train.lr = [...]``) is a nested table in TOML: say to quote it."""
        if isinstance(data, dict):
            for table in ("axes", "set"):
                for key, value in (data.get(table) or {}).items():
                    if isinstance(value, dict) and not set(value) <= set(AxisRange.model_fields):
                        inner = next(iter(value))
                        raise ValueError(
                            f'[{table}] {key}.{inner}: quote a dotted key, "{key}.{inner}" = ... (written bare, '
                            f"TOML reads {key} as a table)"
                        )
        return data

    @field_validator("seeds")
    @classmethod
    def _seeds(cls, v: list[int]) -> list[int]:
        if not v or len(set(v)) != len(v) or any(s < 0 or s > MAX_SEED for s in v):
            raise ValueError(f"seeds must be distinct integers from 0 to {MAX_SEED}, at least one; got {v}")
        if len(v) > MAX_SWEEP_SEEDS:
            raise ValueError(
                f"{len(v)} seeds, more than the {MAX_SWEEP_SEEDS} a sweep may train each cell over "
                "(a learned row's spread needs a few: 3 is the comparisons' budget)"
            )
        return v

    @model_validator(mode="after")
    def _axes(self) -> SweepSpec:
        if not self.axes:
            raise ValueError("a sweep needs at least one axis ([axes])")
        for key, values in self.axes.items():
            if isinstance(values, list) and not values:
                raise ValueError(f"axis {key!r} has no values")
            if isinstance(values, AxisRange) and self.mode == "grid":
                raise ValueError(f'axis {key!r} is a range; a grid needs a list of values (or mode = "random")')
            if key in self.set:
                raise ValueError(f"{key!r} is both an axis and in [set]")
        names = [e.name for e in self.evaluate]
        if len(set(names)) != len(names):
            raise ValueError(f"two evaluations have the same name: {names}")
        return self


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep file.

    Raises:
        ConfigError: the file is missing, not TOML, or not a valid sweep (naming the field).
    """
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read the sweep file {p}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"the sweep file {p} is not valid TOML: {exc}") from None
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{p}: {format_errors(exc)}") from None
    if spec.base is not None and spec.base.endswith(".toml") and not Path(spec.base).is_absolute():
        spec = spec.model_copy(update={"base": str((p.parent / spec.base).resolve())})
    return spec


@dataclass(frozen=True)
class SweepCell:
    """One cell: a point of the axes and a seed."""

    index: int
    point: dict[str, Any]
    seed: int

    @property
    def name(self) -> str:
        return f"cell-{self.index:04d}-seed{self.seed}"

    def values(self, spec: SweepSpec) -> dict[str, Any]:
        """Every dotted key the cell sets: the sweep's ``set`` and the point."""
        return {**spec.set, **self.point}

    def to_dict(self) -> dict[str, Any]:
        return {"index": self.index, "point": to_jsonable(self.point), "seed": self.seed}


def _points(spec: SweepSpec) -> list[dict[str, Any]]:
    keys = list(spec.axes)
    if spec.mode == "grid":
        return [dict(zip(keys, combo)) for combo in itertools.product(*(spec.axes[k] for k in keys))]
    rng = np.random.default_rng(spec.sample_seed)
    points = []
    for _ in range(spec.samples):
        pt: dict[str, Any] = {}
        for k in keys:
            ax = spec.axes[k]
            if isinstance(ax, list):
                pt[k] = ax[int(rng.integers(len(ax)))]
                continue
            lo, hi = (math.log(ax.low), math.log(ax.high)) if ax.log else (ax.low, ax.high)
            v = float(rng.uniform(lo, hi))
            v = math.exp(v) if ax.log else v
            pt[k] = int(round(v)) if ax.integer else v
        points.append(pt)
    return points


#: the most cells a sweep may have (refused by its size before a cell is built)
MAX_CELLS = 10_000
#: the most seeds a sweep trains each cell over
MAX_SWEEP_SEEDS = 64


def cell_count(spec: SweepSpec) -> int:
    """How many cells the sweep has, computed from the axes' sizes (no cell built)."""
    points = (
        math.prod(len(v) for v in spec.axes.values() if isinstance(v, list)) if spec.mode == "grid" else spec.samples
    )
    return int(points) * len(spec.seeds)


def sweep_cells(spec: SweepSpec) -> list[SweepCell]:
    """The cells of a sweep: each point of the axes (the grid, or the random draw) with each seed.

    Raises:
        ConfigError: more than :data:`MAX_CELLS` cells (counted before any is built).
    """
    n = cell_count(spec)
    if n > MAX_CELLS:
        sizes = " x ".join(f"{len(v)} ({k})" for k, v in spec.axes.items() if isinstance(v, list))
        raise ConfigError(
            f"the sweep has {n} cells ({sizes if spec.mode == 'grid' else f'{spec.samples} samples'} x "
            f"{len(spec.seeds)} seed(s)), more than the {MAX_CELLS} a sweep may have: fewer values, or mode = "
            '"random" with fewer samples'
        )
    return [SweepCell(i, pt, s) for i, pt in enumerate(_points(spec)) for s in spec.seeds]


#: the config tables the evaluations build from the plant preset and the setting: a key there reaches no cell
_NOT_READ = {
    "simulation": "the evaluations run the benchmark's simulation (its step dt = 0.01 s, solver and duration); "
    "sweep train.duration for the training episodes' length",
    "uncertainty": "the evaluations run their own schedules ([[evaluate]]) and the training its train.uncertainty",
    "reference": "the evaluations run the plant preset's command",
    "actuator": "the setting gives the actuator (sweep setting instead)",
    "sensors": "the setting gives the sensors (sweep setting instead)",
    "plant": "the sweep's plant is its top-level plant = ..., one per sweep",
    "baseline": "the evaluations run the plant preset's LQR design (a model trained for another design is refused)",
    "metrics": "the cells' metrics are the sweep's (peak, RMS e_y, total variation of u)",
    "stability": "no cell reads [stability]",
}


def _check_reach(spec: SweepSpec, cell: SweepCell, parts: tuple[str, ...], kind: str, trained: bool) -> None:
    """Refuse an axis or ``[set]`` key that the cell's training and evaluations do not read."""
    for key in cell.values(spec):
        if key in ("setting", "controller"):
            continue
        where = f"axis {key!r}" if key in cell.point else f"[set] {key!r}"
        head, _, rest = key.partition(".")
        why = None
        if key == "seed":
            why = "the cells' seeds are the sweep's seeds = [...] list (the cell's seed replaces it)"
        elif head == "controller":
            comp = rest.partition(".")[0]
            if comp not in parts:
                why = f"the cells run {kind}, which has no {comp!r} (its components: {', '.join(parts) or 'none'})"
        elif head == "train":
            if not trained:
                why = f"the cells' controller {kind} is not trained: no cell reads [train]"
            elif rest in ("network", "base"):
                why = f"the cells' {rest} comes from controller = {kind!r}: sweep controller instead (e.g. ann+gru)"
        elif head in _NOT_READ:
            why = _NOT_READ[head]
        else:
            why = "it is not a table a cell reads (controller.<kind>.<key>, train.<key>, setting, controller)"
        if why is not None:
            raise ConfigError(f"{where} reaches no cell: {why}")


def _nested(values: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, v in values.items():
        node = out
        parts = key.split(".")
        if not all(parts):
            raise ConfigError(f"{key!r} is not a dotted config key")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{key!r} sets a key under a value")
        node[parts[-1]] = v
    return out


@dataclass
class CellPlan:
    """What a cell computes, resolved from the sweep (checked before any work)."""

    setting: str
    kind: str
    network: str | None
    config: dict[str, Any] | None  # the training config (resolved, JSON-ready), or None
    tuned: dict[str, Any]  # {kind: {component: values}} for the evaluation


def plan_cell(spec: SweepSpec, cell: SweepCell) -> CellPlan:
    """Resolve a cell: its setting, its controller, its training config and its evaluation's values.

    Raises:
        ConfigError: a key that is not a config key, a value of the wrong type, an unknown kind.
    """
    from lstmac.config.schema import config_to_dict, experiment_defaults, plant_experiment, resolve_config
    from lstmac.experiments.tuned import tuned_tables

    values = cell.values(spec)
    setting = values.pop("setting", spec.setting)
    kind = values.pop("controller", spec.controller)
    if setting not in SETTINGS:
        raise ConfigError(f"{cell.name}: unknown setting {setting!r}; known: {', '.join(SETTINGS)}")
    parts = parse_kind(str(kind))
    nets = [p for p in parts if p in model_kinds()]
    _check_reach(spec, cell, parts, str(kind), bool(nets))
    if not nets and len(spec.seeds) > 1:
        raise ConfigError(
            f"seeds = {spec.seeds}: the cells' controller {kind} is not trained and the evaluations do not read "
            "the cell's seed (their run seeds are the benchmark's), so every seed gives the same row: give one seed"
        )
    layer = _nested(values)
    tables = {c: dict(v) for c, v in (layer.get("controller") or {}).items() if isinstance(v, dict)}
    tuned = (
        {k: {c: dict(v) for c, v in t.items()} for k, t in tuned_tables(spec.plant, setting).items()}
        if spec.plant in ("b747", "wing-rock")
        else {}
    )
    own = {c: {**(tuned.get(kind, {}).get(c) or {}), **v} for c, v in tables.items() if c in parts}
    if own:
        tuned[kind] = {**tuned.get(kind, {}), **own}
    if not nets:
        for comp in parts:  # the values the evaluation runs with, checked now
            try:
                config_for(comp, (tuned.get(kind) or {}).get(comp) or {})
            except ConfigError as exc:
                raise ConfigError(
                    f"{cell.name} ({', '.join(f'{k} = {v!r}' for k, v in cell.point.items())}): {exc}"
                ) from None
        return CellPlan(setting, kind, None, None, tuned)
    if len(parts) != 2 or parts[1] != nets[0]:
        raise ConfigError(
            f"{cell.name}: a trained controller is a base law and a network, e.g. cl-mrac+lstm; got {kind!r}"
        )
    base_law, net = parts
    if base_law != "ann" and base_law not in tables:  # over a peer at its strongest, as lstmac train does
        found = (tuned.get(base_law) or {}).get(base_law)
        if found:
            layer.setdefault("controller", {})[base_law] = dict(found)
    layer.setdefault("train", {}).update({"base": base_law, "network": net})
    layer["seed"] = cell.seed
    layer.setdefault("plant", {}).setdefault("preset", spec.plant)
    if spec.base is None:
        base = plant_experiment(spec.plant, TRAIN_COMMANDS[setting])
    elif spec.base.endswith(".toml"):
        from lstmac.config.schema import read_config_file

        base = read_config_file(spec.base)
    else:
        base = experiment_defaults(spec.base)
    try:
        cfg = resolve_config(base, layer, source="the sweep's [set] and axes")
    except ConfigError as exc:
        raise ConfigError(f"{cell.name} ({', '.join(f'{k} = {v!r}' for k, v in cell.point.items())}): {exc}") from None
    return CellPlan(setting, kind, net, config_to_dict(cfg), tuned)


def _evaluate(spec: SweepSpec, plan: CellPlan, ev: Evaluation, models: dict[str, list[str]]) -> dict[str, Any]:
    from lstmac.core.plant import get_plant
    from lstmac.core.uncertainty import get_uncertainty
    from lstmac.experiments.benchmark import run_benchmark

    setting = ev.setting or plan.setting
    kw: dict[str, Any] = dict(
        plant=spec.plant, controllers=[plan.kind], setting=setting, models=models or None, tuned=plan.tuned
    )
    if ev.kind == "benchmark":
        res = run_benchmark(n=ev.n, seed=ev.seed, duration=ev.duration or 60.0, **kw)
    else:
        from lstmac.config.assembly import default_duration

        pl = get_plant(spec.plant)
        name = ev.schedule or TEST_SCHEDULES.get(spec.plant, "paper-test")
        unc = get_uncertainty(name, pl.state_names, scale=ev.scale, m=pl.m)
        res = run_benchmark(
            schedules=[unc], schedule_name=f"{name} x {ev.scale:g}", duration=ev.duration or default_duration(unc), **kw
        )
    row = res.controllers[0]
    out: dict[str, Any] = {"diverged": row.n_diverged, "runs": len(row.metrics["diverged"])}
    for key in (res.shown(k) for k in CELL_METRICS):
        if ev.kind == "benchmark":
            out[f"{key}_median"] = row.stat(key, 0.5)
            out[f"{key}_p90"] = row.stat(key, 0.9)
        else:
            out[key] = row.stat(key, 0.5)
    return out


def run_cell(
    spec_data: dict[str, Any], cell_data: dict[str, Any], out: str, cache: str | None = None
) -> dict[str, Any]:
    """Compute one cell in ``out`` (its run folder): train (resuming from its checkpoints), evaluate,
    write ``result.json``.  A finished cell's result is read back.  This is the task a worker runs.
    ``cache``: the sweep's compilation cache (:func:`lstmac._jax.enable_compilation_cache`), shared
    by the cells of the same shapes."""
    import os
    import socket
    import time

    from lstmac._jax import enable_compilation_cache
    from lstmac.store.runfolder import lock_folder

    if cache:
        enable_compilation_cache(cache)
    from lstmac.config.schema import resolve_config
    from lstmac.training.runs import run_training

    spec = SweepSpec.model_validate(spec_data)
    cell = SweepCell(int(cell_data["index"]), dict(cell_data["point"]), int(cell_data["seed"]))
    folder = Path(out)
    done = folder / "result.json"
    if done.exists():
        return upgrade_cell(read_json(done), spec.plant)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with lock_folder(folder):
        attempts = folder / "attempts.jsonl"  # every start of the cell, on which worker
        with open(attempts, "a") as fh:
            fh.write(json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "time": time.time()}) + "\n")
        plan = plan_cell(spec, cell)
        write_json(folder / "cell.json", {**cell.to_dict(), "setting": plan.setting, "controller": plan.kind})
        result: dict[str, Any] = {
            **cell.to_dict(),
            "name": cell.name,
            "setting": plan.setting,
            "controller": plan.kind,
            "metrics": {},
        }
        models: dict[str, list[str]] = {}
        if plan.config is not None:
            cfg = resolve_config(plan.config, source=f"{cell.name}'s config")
            run = run_training(cfg, folder / "train", resume=True, progress=False)
            models = {plan.network: [str(d) for d in run.model_dirs]}
            result["train"] = {
                "seconds": run.seconds,
                "episodes": len(run.logs[run.seeds[0]]),
                "best_score": float(run.best_score[0]),
                "best_episode": int(run.best_episode[0]),
            }
        t_eval = time.perf_counter()
        for ev in spec.evaluate:
            result["metrics"][ev.name] = _evaluate(spec, plan, ev, models)
        result["eval_seconds"] = time.perf_counter() - t_eval
        result["seconds"] = time.perf_counter() - t0
        result["meta"] = run_metadata(seed=cell.seed)
        write_json(done, result)
    return result


@dataclass
class SweepResult:
    """A sweep's cells and their metrics."""

    spec: SweepSpec
    cells: list[dict[str, Any]]
    seconds: float = float("nan")
    workers: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    #: the files :meth:`save` wrote, and what it could not write with the reason
    written: list[str] = field(default_factory=list)
    not_written: dict[str, str] = field(default_factory=dict)

    @property
    def axes(self) -> list[str]:
        return list(self.spec.axes)

    def to_dataframe(self) -> pd.DataFrame:
        """One row per cell: the axes, the seed, each evaluation's metrics (``<evaluation>.<metric>``),
        the training's episodes, best validation score and seconds."""
        import pandas as pd

        rows = []
        for c in sorted(self.cells, key=lambda c: (c["index"], c["seed"])):
            row: dict[str, Any] = {"cell": c["name"], "index": c["index"], "seed": c["seed"]}
            row.update({k: (json.dumps(v) if isinstance(v, (list, dict)) else v) for k, v in c["point"].items()})
            row.update({"setting": c["setting"], "controller": c["controller"]})
            for ev, met in c["metrics"].items():
                row.update({f"{ev}.{k}": v for k, v in met.items()})
            for k, v in (c.get("train") or {}).items():
                row[f"train.{k}" if k != "seconds" else "train_seconds"] = v
            row["cell_seconds"] = c.get("seconds")
            rows.append(row)
        return pd.DataFrame(rows)

    def metric_columns(self) -> list[str]:
        df = self.to_dataframe()
        names = tuple(f"{ev.name}." for ev in self.spec.evaluate)
        return [c for c in df.columns if c.startswith(names) and not c.endswith((".runs", ".diverged"))]

    def summary(self) -> pd.DataFrame:
        """One row per point of the axes: the median over the seeds of each metric, and its lowest and
        highest value over the seeds."""
        df = self.to_dataframe()
        metrics = self.metric_columns()
        rows = []
        for idx, grp in df.groupby("index", sort=True):
            row = {"index": idx, **{a: grp[a].iloc[0] for a in self.axes}, "seeds": len(grp)}
            for m in metrics:
                vals = grp[m].to_numpy(dtype=float)
                row[m] = float(np.median(vals))
                row[f"{m} min"], row[f"{m} max"] = float(np.min(vals)), float(np.max(vals))
            rows.append(row)
        import pandas as pd

        return pd.DataFrame(rows)

    def plot(self, fig_dir: str | Path) -> dict[str, str]:
        """A figure per axis: each metric against the axis (the median over the seeds, bars from the
        lowest to the highest seed), one line per combination of the other axes."""
        import matplotlib.pyplot as plt

        fig_dir = Path(fig_dir)
        fig_dir.mkdir(parents=True, exist_ok=True)
        summ = self.summary()
        metrics = [m for m in self.metric_columns() if not m.endswith(" min") and not m.endswith(" max")]
        out = {}
        for axis in self.axes:
            others = [a for a in self.axes if a != axis]
            numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in summ[axis])
            fig, axs = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.4), squeeze=False)
            for ax, m in zip(axs[0], metrics):
                groups = summ.groupby(others, sort=True) if others else [((), summ)]
                for key, grp in groups:
                    grp = grp.sort_values(axis) if numeric else grp
                    x = grp[axis].to_numpy(dtype=float) if numeric else np.arange(len(grp))
                    y = grp[m].to_numpy(dtype=float)
                    err = np.vstack(
                        [y - grp[f"{m} min"].to_numpy(dtype=float), grp[f"{m} max"].to_numpy(dtype=float) - y]
                    )
                    key = key if isinstance(key, tuple) else (key,)
                    lab = ", ".join(f"{o.split('.')[-1]}={k}" for o, k in zip(others, key)) or None
                    ax.errorbar(x, y, yerr=err, marker="o", capsize=3, label=lab)
                    if not numeric:
                        ax.set_xticks(x, [str(v) for v in grp[axis]])
                if numeric and len(summ[axis]) and min(summ[axis]) > 0 and max(summ[axis]) / min(summ[axis]) > 20:
                    ax.set_xscale("log")
                ax.set_xlabel(axis)
                ax.set_title(m, fontsize=9)
                ax.grid(alpha=0.3)
                if others:
                    ax.legend(fontsize=7)
            fig.suptitle(
                f"sweep over {axis} (median over {len(self.spec.seeds)} seed(s); bars: seed min-max)", fontsize=9
            )
            fig.tight_layout()
            name = f"axis_{axis.replace('.', '_')}.png"
            fig.savefig(fig_dir / name, dpi=110)
            plt.close(fig)
            out[axis] = name
        return out

    def best(self, metric: str | None = None) -> dict[str, Any]:
        """The point with the lowest median of ``metric`` (default: the first evaluation's peak)."""
        summ = self.summary()
        metric = metric or self.metric_columns()[0]
        row = summ.loc[summ[metric].astype(float).idxmin()]
        return {"metric": metric, "value": float(row[metric]), **{a: row[a] for a in self.axes}}

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        summ = self.summary()
        metrics = [m for m in self.metric_columns()]
        lines = [
            f"# Sweep: {', '.join(self.axes)}",
            "",
            f"{len(self.cells)} cells ({len(summ)} points x {len(self.spec.seeds)} seed(s)), plant "
            f"{self.spec.plant}, setting {self.spec.setting}, controller {self.spec.controller}, mode "
            f"{self.spec.mode}; {self.workers} worker(s), {self.seconds:.0f} s.",
            "",
            "Each metric: the median over the seeds [lowest, highest]; peak and RMS of e_y and the total "
            "variation of u, in degrees (deg, deg/s) where the name ends in `_deg`, else in SI units.",
            "",
            "| " + " | ".join(self.axes) + " | " + " | ".join(metrics) + " |",
            "|" + " --- |" * (len(self.axes) + len(metrics)),
        ]
        for _, row in summ.iterrows():
            cells = [f"{row[m]:.4g} [{row[f'{m} min']:.4g}, {row[f'{m} max']:.4g}]" for m in metrics]
            lines.append("| " + " | ".join(str(row[a]) for a in self.axes) + " | " + " | ".join(cells) + " |")
        if metrics:
            b = self.best()
            lines += [
                "",
                f"Lowest median {b['metric']}: {b['value']:.4g} at "
                + ", ".join(f"{a} = {b[a]}" for a in self.axes)
                + ".",
            ]
        for axis, name in (figures or {}).items():
            lines += ["", f"![{axis}](figures/{name})"]
        return "\n".join(lines) + "\n"

    def save(self, out: str | Path) -> list[str]:
        """Write results.csv, results.parquet (if pyarrow is installed), summary.csv, figures and report.md."""
        out = Path(out)
        df = self.to_dataframe()
        atomic_write_text(out / "results.csv", df.to_csv(index=False))
        files = ["results.csv", "summary.csv", "report.md"]
        self.not_written = {}
        tmp = out / ".results.parquet.tmp"
        try:
            df.to_parquet(tmp, index=False)
            tmp.replace(out / "results.parquet")
            files.insert(1, "results.parquet")
        except ImportError:
            tmp.unlink(missing_ok=True)
            (out / "results.parquet").unlink(missing_ok=True)  # never a stale one beside new tables
            self.not_written["results.parquet"] = "pyarrow is not installed (pip install pyarrow)"
        atomic_write_text(out / "summary.csv", self.summary().to_csv(index=False))
        figs = self.plot(out / "figures")
        atomic_write_text(out / "report.md", self.to_markdown(figs))
        self.written = files + [f"figures/{n}" for n in figs.values()]
        return list(self.written)


def run_sweep(
    spec: SweepSpec,
    out: str | Path,
    *,
    cluster: Cluster | None = None,
    progress: Callable[[int, int, str], None] | None = None,
    source: str = "",
) -> SweepResult:
    """Run every cell of a sweep (on ``cluster``, a :class:`lstmac.experiments.cluster.Cluster` that is open, or
    one after the other in this process), then write the tables, the figures and report.md.

    Arguments:
        spec: the sweep (:func:`load_sweep`).
        out: the sweep's folder; a folder that holds this sweep is resumed (its finished cells are
            kept), one that holds another sweep is refused.
        cluster: where the cells run (None: here, in order).
        progress: called with ``(finished cells, cells, the cell's name)``.
        source: the sweep file's text, kept as OUT/sweep.toml.

    Raises:
        ConfigError: a cell whose config is invalid (before any work), or OUT holding another sweep.
    """
    import time

    from lstmac.store.runfolder import lock_folder

    out = Path(out)
    cells = sweep_cells(spec)
    for c in cells:  # every cell's config checked before any work
        plan_cell(spec, c)
    spec_data = spec.model_dump(mode="json")
    t0 = time.perf_counter()
    from lstmac.store.runfolder import refuse_foreign

    refuse_foreign(out, "sweep")
    with lock_folder(out):
        known = out / "sweep.json"
        if known.exists() and read_json(known).get("spec") != spec_data:
            done_before = sorted(p.parent.name for p in (out / "cells").glob("*/result.json"))
            if done_before:
                raise ConfigError(
                    f"{out} holds another sweep with {len(done_before)} finished cell(s) (its sweep.json differs); "
                    "choose another --out"
                )
            known.unlink()  # another sweep that finished no cell (it failed at its start): this one replaces it
        if not known.exists():
            write_json(known, {"spec": spec_data, "cells": len(cells)})
            if source:
                atomic_write_text(out / "sweep.toml", source)
        todo = [c for c in cells if not (out / "cells" / c.name / "result.json").exists()]
        results = {
            c.name: upgrade_cell(read_json(out / "cells" / c.name / "result.json"), spec.plant)
            for c in cells
            if c not in todo
        }
        finished = len(results)
        if progress is not None and finished:
            progress(finished, len(cells), "(finished before)")
        from lstmac._jax import compilation_cache_dir

        cache = compilation_cache_dir(out)
        args = [(spec_data, c.to_dict(), str(out / "cells" / c.name), cache) for c in todo]

        def step(n: int, total: int, key: str, res: Any) -> None:
            results[res["name"]] = res
            if progress is not None:
                progress(finished + n, len(cells), res["name"])

        if cluster is None:
            for i, a in enumerate(args, start=1):
                step(i, len(args), todo[i - 1].name, run_cell(*a))
        else:
            cluster.map(run_cell, args, keys=[c.name for c in todo], progress=step)
        result = SweepResult(
            spec,
            [results[c.name] for c in cells],
            time.perf_counter() - t0,
            cluster.n_workers if cluster is not None else 1,
        )
        result.save(out)
        write_json(
            out / "run.json",
            run_metadata(
                seed=spec.seeds[0],
                seconds=result.seconds,
                workers=result.workers,
                cells=len(cells),
                ran=len(todo),
                scheduler=getattr(cluster, "address", None),
            ),
        )
    return result
