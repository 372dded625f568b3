"""Every controller on the same plant, schedules and metrics, in one setting (``lstmac benchmark``).

:func:`run_benchmark` builds each controller from a config (the plant's experiment preset,
the setting, the tuned values of :mod:`lstmac.experiments.tuning` and the trained model
folders), runs all its schedules as one batch through the public loop
(:meth:`~lstmac.Simulator.rollout_fn` and :func:`~lstmac.core.simulator.execute`), and computes
per run:

* ``peak_e_y``, ``rms_e_y``: peak and RMS of the tracked output's error (q on the b747,
  phi on wing rock);
* ``peak_e_<state>``, ``rms_e_<state>`` for every plant state;
* ``peak_rate_u``: peak ``|du/dt|`` of the applied input (finite differences of the samples);
* ``total_variation_u``: total variation of the applied input;
* ``frac_rate_sat``: fraction of steps in rate saturation;
* ``diverged``: the run produced inf or NaN (its metrics are then inf).

(:func:`lstmac.core.metrics.batch_metrics`: in SI units, each angle with its ``_deg`` companion, the
column the tables show.)

:class:`BenchmarkResult` holds the per-run numbers and renders itself: the table of the
median and the 90th percentile of each metric with the ratio of the medians to the
perfect-knowledge canceller (``oracle``), markdown / JSON / CSV, box plots and the figure
of peak error against the total variation of u.  Nothing here writes prose from anything but
the result's own numbers.

:func:`plan_benchmark` checks every input of a benchmark (plant, settings, controllers, tuned
file, model folders, schedule, sizes) before any work and returns a :class:`BenchmarkPlan`;
:func:`run_benchmarks` runs a plan setting by setting, saving each finished controller as a
unit of its :class:`~lstmac.store.runfolder.RunFolder`, so that an interrupted benchmark resumes.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lstmac._errors import ConfigError, LstmacError
from lstmac._jax import jax
from lstmac.config.assembly import build, default_duration
from lstmac.controllers.registry import model_kinds, parse_kind
from lstmac.core.budget import check_seed, check_steps
from lstmac.core.generator import ScheduleGenerator
from lstmac.core.plots import plt, save_figure
from lstmac.core.simulator import execute, steps_for
from lstmac.core.uncertainty import get_uncertainty
from lstmac.core.units import display_unit
from lstmac.experiments.benchmark_result import (  # noqa: F401
    BOUNDS,
    METRICS,
    ORACLE_FLOOR,
    RANDOM_RUN_SEED_BASE,
    RATIO_BOUNDS,
    BenchmarkResult,
    ControllerRuns,
    floats,
    fmt,
    quantile,
    shown_unit,
    stat_of,
    tradeoff_figure,
    upgrade_metrics,
)
from lstmac.experiments.setup import (
    METRIC_SIGNALS,
    batch_metrics,
    check_plant,
    check_setting,
    controller_config,
    run_metrics,
)
from lstmac.experiments.tuned import read_tuned, tuned_tables
from lstmac.store.io import atomic_write_text, run_metadata, write_json
from lstmac.store.model import load_model
from lstmac.store.runfolder import RunFolder

if TYPE_CHECKING:
    from lstmac.experiments.cluster import Cluster

__all__ = [
    "BenchmarkResult",
    "BenchmarkPlan",
    "ControllerRuns",
    "METRICS",
    "run_benchmark",
    "run_benchmarks",
    "plan_benchmark",
    "save_benchmark",
    "controller_config",
    "batch_metrics",
    "run_metrics",
    "tuned_tables",
    "tradeoff_figure",
    "stat_of",
    "upgrade_metrics",
    "parse_model_specs",
    "expand_model_dirs",
    "models_for",
    "controller_values",
    "DEFAULT_PEERS",
    "BENCHMARK_OUTPUTS",
    "BOUNDS",
    "RATIO_BOUNDS",
]

#: the controllers of ``lstmac benchmark`` by default.
DEFAULT_PEERS = (
    "baseline",
    "ann",
    "mrac",
    "cl-mrac",
    "l1",
    "deep-mrac",
    "lb-lstm",
    "indi",
    "eso",
    "kf-dob",
    "oracle",
    "oracle-measured",
)

#: the files a benchmark folder holds (to recognise one written before manifests).
BENCHMARK_OUTPUTS = (
    "report.md",
    "run.json",
    "benchmark_*.json",
    "table_*.md",
    "table_*.csv",
    "runs_*.csv",
    "figures/boxes_*.png",
    "figures/tradeoff_*.png",
)


def run_benchmark(
    *,
    plant: str = "b747",
    controllers: Sequence[str],
    setting: str = "limits",
    schedules: Sequence[Any] | None = None,
    schedule_name: str = "random",
    n: int = 200,
    seed: int = 0,
    duration: float = 60.0,
    dt: float = 0.01,
    tuned: Mapping[str, Any] | None = None,
    models: Mapping[str, str] | None = None,
    run_seed_base: int | None = None,
    run_seeds: Sequence[int] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    done: Mapping[str, ControllerRuns] | None = None,
    on_controller: Callable[[ControllerRuns], None] | None = None,
    cluster: Cluster | None = None,
    on_chunk: Callable[[str, int, int], None] | None = None,
) -> BenchmarkResult:
    """Run every controller on the same schedules in one setting.

    Arguments:
        plant: plant preset.
        controllers: controller kinds (``baseline``, ``ann``, ``ann+lstm``, ``l1``...).
        setting: ``ideal``, ``limits`` or ``real``.
        schedules: the schedules (default: ``n`` from the generator's test split of ``seed``).
        schedule_name: a label for the table ("random", "paper-test x 1"...).
        n: number of random schedules (ignored when ``schedules`` is given).
        seed: the generator's seed.
        duration, dt: run length and step.
        tuned: ``{kind: {component: values}}`` of this plant and setting.
        models: ``{component kind: model folder}``, or ``{component kind: [folders]}``: a controller
            that runs with several trained models (one per training seed) runs every schedule with
            each, and its row is the median over the models (:meth:`ControllerRuns.stat`).
        run_seed_base: run ``i`` uses seed ``run_seed_base + i`` (initial weights, noise); default
            :data:`RANDOM_RUN_SEED_BASE` for the generator's schedules, and ``seed`` for given
            schedules (a preset's run 0 is then ``lstmac simulate --seed 0``'s run, and the studies').
        run_seeds: each run's seed, over ``run_seed_base`` (a subset of another benchmark's runs,
            with the seeds they had there).
        progress: called with ``(controller, index, total)`` before each controller.
        done: controllers already run (a resumed benchmark): taken as they are, not run again.
        on_controller: called with each controller's runs as soon as they are finished.
        cluster: an open :class:`lstmac.experiments.cluster.Cluster`: each controller's schedules are split into
            chunks (:func:`benchmark_chunks`) that its workers run; every run's numbers are those of
            the batch in one process (the runs of a batch are independent).
        on_chunk: with a cluster, called with ``(controller, chunks finished, chunks)`` as each
            chunk finishes.

    Returns:
        A :class:`BenchmarkResult`.
    """
    if not controllers:
        raise ConfigError("no controllers given")
    check_seed(seed, "the generator's seed")
    first = build(controller_config(plant, "baseline", setting, dt=dt))
    design = first.design
    if run_seed_base is None:
        run_seed_base = RANDOM_RUN_SEED_BASE if schedules is None else seed
    if schedules is None:
        gen = ScheduleGenerator(design, first.reference, duration=duration)
        schedules = gen.schedules(n, seed=seed, split="test")
    schedules = list(schedules)
    if run_seeds is None:
        run_seeds = [run_seed_base + i for i in range(len(schedules))]
    run_seeds = [int(x) for x in run_seeds]
    if len(run_seeds) != len(schedules):
        raise ConfigError(f"{len(run_seeds)} run seeds for {len(schedules)} schedules")
    pl = first.plant
    out_idx = int(np.argmax(np.abs(pl.C_p[:, 0])))
    units = {"y": shown_unit(pl.state_units[out_idx]), "u": shown_unit(pl.input_units[0])}
    act = first.actuator
    rate = None
    runs = []
    for i, kind in enumerate(controllers):
        if progress is not None:
            progress(kind, i, len(controllers))
        if done is not None and kind in done:
            runs.append(done[kind])
            continue
        t0 = time.perf_counter()
        members = _model_members(kind, models or {})
        per_member = []
        for member in members:  # a learned controller: once per trained model (training seed)
            cfg = controller_config(plant, kind, setting, tuned=tuned, models=member, dt=dt)
            if cluster is not None and len(schedules) > 1:
                per_member.append(
                    _on_cluster(
                        cluster, plant, kind, setting, tuned, member, schedules, run_seeds, duration, dt, on_chunk
                    )
                )
                continue
            per_member.append(benchmark_chunk(plant, kind, setting, tuned, member, schedules, run_seeds, duration, dt))
        config = _values_of(cfg)
        if len(members) == 1:
            runs.append(ControllerRuns(kind, per_member[0], time.perf_counter() - t0, config))
        else:
            met = {k: np.concatenate([np.asarray(m[k]) for m in per_member]) for k in per_member[0]}
            labels = _member_labels(members)
            index = np.repeat(np.arange(len(members)), len(schedules))
            runs.append(ControllerRuns(kind, met, time.perf_counter() - t0, config, labels, index))
        if on_controller is not None:
            on_controller(runs[-1])
    rate_max = getattr(act, "rate_max", None)
    if rate_max is not None and np.all(np.isfinite(np.asarray(rate_max))):
        rate = float(np.asarray(rate_max)[0]) * display_unit(pl.input_units[0])[0]
    summ = [] if not schedule_name.startswith("random") else [u.summary() for u in schedules[:5]]
    return BenchmarkResult(
        plant,
        setting,
        schedule_name,
        len(schedules),
        seed,
        run_seeds,
        duration,
        dt,
        pl.output_names[0],
        units,
        runs,
        rate,
        summ,
    )


def benchmark_chunk(
    plant: str,
    kind: str,
    setting: str,
    tuned: Mapping[str, Any] | None,
    member: Mapping[str, str],
    schedules: Sequence[Any],
    run_seeds: Sequence[int],
    duration: float,
    dt: float,
) -> dict[str, np.ndarray]:
    """One controller (with one trained model) on some schedules, batched: the per-run metrics
    (:func:`lstmac.paper.evaluation.run_metrics`).  The unit a cluster's worker runs."""
    cfg = controller_config(plant, kind, setting, tuned=tuned, models=member, dt=dt)
    exp = build(cfg)
    fn, rruns = exp.simulator.rollout_fn(
        list(schedules), duration=duration, seeds=list(run_seeds), record=METRIC_SIGNALS
    )
    traj = execute(fn, rruns)
    sig, _ = traj.to_numpy()
    met = run_metrics(sig, traj.diverged_step, design=exp.design, dt=dt)
    del traj, sig, fn, rruns, exp
    jax.clear_caches()  # no other controller reuses this one's compiled loop: free it
    return {k: np.asarray(v) for k, v in met.items()}


def benchmark_chunks(n_runs: int, workers: int) -> list[tuple[int, int]]:
    """How a cluster splits a controller's runs: about two chunks per worker (so that a slow chunk
    does not hold the others back), each of at least 8 runs; ``[(start, stop), ...]``."""
    n_chunks = max(1, min(2 * max(workers, 1), n_runs // 8))
    edges = np.linspace(0, n_runs, n_chunks + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:]) if b > a]


def _on_cluster(
    cluster: Cluster,
    plant: str,
    kind: str,
    setting: str,
    tuned: Mapping[str, Any] | None,
    member: Mapping[str, str],
    schedules: Sequence[Any],
    run_seeds: Sequence[int],
    duration: float,
    dt: float,
    on_chunk: Callable[[str, int, int], None] | None,
) -> dict[str, np.ndarray]:
    chunks = benchmark_chunks(len(schedules), cluster.n_workers)
    args = [
        (plant, kind, setting, tuned, dict(member), list(schedules[a:b]), list(run_seeds[a:b]), duration, dt)
        for a, b in chunks
    ]

    def step(done: int, total: int, key: str, _res: Any) -> None:
        if on_chunk is not None:
            on_chunk(kind, done, total)

    parts = cluster.map(
        benchmark_chunk, args, keys=[f"benchmark-{setting}-{kind}-{a}-{b}" for a, b in chunks], progress=step
    )
    return {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in parts[0]}


def save_benchmark(
    results: Sequence[BenchmarkResult], out: str | Path, *, meta: Mapping[str, Any] | None = None, run_json: bool = True
) -> Path:
    """Write the tables (markdown, JSON, CSV), per-run CSV, figures, report.md and run.json into ``out``
    (``run_json=False`` keeps an existing run.json: a re-render does not change what produced the numbers).

    Returns the report's path; :func:`benchmark_files` lists every file it writes."""
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    sections = []
    for res in results:
        tag = f"{res.plant}_{res.setting}"
        figures = {k: f"figures/{v}" for k, v in res.plot(fig_dir).items()}
        atomic_write_text(out / f"table_{tag}.md", res.table_markdown() + "\n")
        atomic_write_text(out / f"table_{tag}.csv", res.to_csv())
        atomic_write_text(out / f"runs_{tag}.csv", res.runs_csv())
        write_json(out / f"benchmark_{tag}.json", res.to_dict())
        sections.append(res.to_markdown(figures))
    if len(results) > 1:
        fig = tradeoff_figure({r.setting: r for r in results}, title=f"{results[0].plant}, {results[0].schedule}")
        name = save_figure(fig, fig_dir / f"tradeoff_{results[0].plant}_all.png")
        plt.close(fig)
        sections.append(f"![Peak error against the total variation of u, every setting](figures/{Path(name).name})\n")
    total = sum(c.seconds for r in results for c in r.controllers)
    head = [
        f"# lstmac benchmark: {results[0].plant}, {results[0].schedule}",
        "",
        f"Settings: {', '.join(r.setting for r in results)}; wall-clock {total:.1f} s in all.",
        "",
    ]
    atomic_write_text(out / "report.md", "\n".join(head + sections))
    if run_json or not (out / "run.json").exists():
        write_json(out / "run.json", run_metadata(seed=results[0].seed, total_s=total, **dict(meta or {})))
    return out / "report.md"


def benchmark_files(results: Sequence[BenchmarkResult]) -> list[str]:
    """The files :func:`save_benchmark` writes for these results (names inside the folder)."""
    names = ["report.md", "run.json"]
    for res in results:
        tag = f"{res.plant}_{res.setting}"
        names += [
            f"table_{tag}.md",
            f"table_{tag}.csv",
            f"runs_{tag}.csv",
            f"benchmark_{tag}.json",
            f"figures/boxes_{tag}.png",
            f"figures/tradeoff_{tag}.png",
        ]
    if len(results) > 1:
        names.append(f"figures/tradeoff_{results[0].plant}_all.png")
    return names


# ------------------------------------------------------------------ the job
def parse_model_specs(specs: Sequence[str] | None, *, several: bool = True) -> dict[str, Any]:
    """``--model`` values -> ``{key: [folders]}`` (or ``{kind: folder}`` with ``several=False``).

    Each spec is ``[SETTING:]KIND=DIR[,DIR...]``: KIND must be a kind that runs a trained model
    (``lstm``, ``gru``), named once per setting; ``SETTING:`` (``ideal``, ``limits``, ``real``) gives
    the models of that setting only, over a spec without one; several folders are several trained
    models (one per training seed), and a training folder whose ``seed-<s>/model`` folders hold
    the models of several seeds (``lstmac reproduce``'s ``train/``) stands for all of them.

    Arguments:
        specs: the ``--model`` values.
        several: accept several models and settings (``lstmac benchmark``); without, one model per
            kind (``lstmac tune``).
    """
    out: dict[str, Any] = {}
    known = model_kinds()
    for spec in specs or ():
        if "=" not in str(spec):  # a shipped model's name (lstmac models)
            shipped = _shipped(str(spec))
            key = f"{shipped.setting}:{shipped.kind.rpartition('+')[2]}" if several else shipped.kind.rpartition("+")[2]
            if key in out:
                raise ConfigError(f"--model names {key} twice")
            out[key] = [str(f) for f in shipped.folders]
            continue
        key, sep, paths = str(spec).partition("=")
        setting, colon, kind = key.rpartition(":")
        if not sep or not kind or not paths or (colon and not setting):
            raise ConfigError(
                f"--model takes [SETTING:]KIND=DIR[,DIR...] (e.g. lstm=runs/paper/train/seed-0/model), got {spec!r}"
            )
        if kind not in known:
            raise ConfigError(
                f"--model {spec}: {kind!r} is not a controller kind that runs a trained model; "
                f"those are: {', '.join(known)}"
            )
        if setting:
            check_setting(setting)
            if not several:
                raise ConfigError(
                    f"--model {spec}: this command takes one model per kind, for every setting (KIND=DIR)"
                )
        dirs = [d for part in paths.split(",") if part for d in expand_model_dirs(part)]
        if not dirs:
            raise ConfigError(f"--model takes [SETTING:]KIND=DIR[,DIR...], got {spec!r}")
        if key in out:
            raise ConfigError(f"--model names {key} twice ({', '.join(map(str, out[key]))} and {paths})")
        if not several and len(dirs) > 1:
            raise ConfigError(f"--model {spec}: this command takes one model per kind, got {len(dirs)}")
        out[key] = dirs
    return out if several else {k: v[0] for k, v in out.items()}


def _shipped(name: str) -> Any:
    """The shipped model of that name, or a ConfigError naming the shipped ones."""
    from lstmac.store.shipped import shipped_model, shipped_models

    found = shipped_model(name)
    if found is None:
        names = [m.name for m in shipped_models()]
        raise ConfigError(
            f"--model {name}: neither [SETTING:]KIND=DIR nor the name of a shipped model "
            f"({', '.join(names) if names else 'none ship with this lstmac'}; lstmac models lists them)"
        )
    return found


def shipped_rows(specs: Sequence[str] | None) -> list[str]:
    """The controller kinds of the shipped models that ``--model`` values name (their rows)."""
    return [_shipped(str(s)).kind for s in specs or () if "=" not in str(s)]


def expand_model_dirs(path: str | Path) -> list[str]:
    """A model folder (or a training folder with ``model/``) as itself; a multi-seed training
    folder (``seed-<s>/model``) as its models in the order of their seeds."""
    p = Path(path)
    if (p / "model.json").exists() or (p / "model" / "model.json").exists():
        return [str(path)]
    seeds = [d.parent for d in p.glob("seed-*/model/model.json")]

    def seed_of(d: Path) -> tuple[int, str]:
        tail = d.parent.name.removeprefix("seed-")
        return (int(tail), "") if tail.isdigit() else (1 << 62, tail)

    return [str(d) for d in sorted(seeds, key=seed_of)] or [str(path)]


def _folders(v: Any) -> list[str]:
    """One model folder or several, as a list of strings."""
    return [str(v)] if isinstance(v, (str, Path)) else [str(x) for x in v]


def models_for(models: Mapping[str, Any], setting: str) -> dict[str, list[str]]:
    """The model folders of one setting from :func:`parse_model_specs`' table: ``SETTING:KIND``
    over ``KIND``."""
    out = {k: _folders(v) for k, v in models.items() if ":" not in k}
    for key, v in models.items():
        s, _, kind = key.partition(":")
        if kind and s == setting:
            out[kind] = _folders(v)
    return out


def _values_of(cfg: Any) -> dict[str, Any]:
    """A built controller's resolved component settings, as a row of a benchmark records them."""
    return {k: cfg.controller.component_config(k).model_dump(mode="json") for k in cfg.controller.components()}


def controller_values(
    plant: str,
    kind: str,
    setting: str,
    *,
    tuned: Mapping[str, Any] | None = None,
    models: Mapping[str, Any] | None = None,
    dt: float = 0.01,
) -> tuple[dict[str, Any], list[str]]:
    """What :func:`run_benchmark` would run ``kind`` with: its row's ``config`` and its models' labels
    (``ControllerRuns.config`` and ``.members``; no labels for one model or none)."""
    members = _model_members(kind, models or {})
    config = _values_of(controller_config(plant, kind, setting, tuned=tuned, models=members[-1], dt=dt))
    return config, (_member_labels(members) if len(members) > 1 else [])


def _member_labels(members: Sequence[Mapping[str, str]]) -> list[str]:
    """Each trained model's label (its folder), as ``ControllerRuns.members`` records them."""
    return [next(iter(m.values())) for m in members]


def _model_members(kind: str, models: Mapping[str, Any]) -> list[dict[str, str]]:
    """One ``{component kind: folder}`` per trained model that the controller ``kind`` runs with."""
    lists = {c: _folders(models[c]) for c in parse_kind(kind) if c in models}
    n = max((len(v) for v in lists.values()), default=1)
    bad = [c for c, v in lists.items() if len(v) not in (1, n)]
    if bad:
        raise ConfigError(
            f"{kind} runs {', '.join(lists)} models, and their numbers of folders differ "
            f"({', '.join(f'{c}: {len(v)}' for c, v in lists.items())})"
        )
    return [{c: v[j if len(v) > 1 else 0] for c, v in lists.items()} for j in range(n)]


@dataclass
class BenchmarkPlan:
    """A checked benchmark (:func:`plan_benchmark`): everything :func:`run_benchmarks` needs."""

    plant: str
    settings: list[str]
    controllers: list[str]
    schedule: str
    scale: float
    n: int
    seed: int
    duration: float
    dt: float
    tuned: dict[str, dict[str, Any]]  # setting -> {kind: {component: values}}
    tuned_source: str
    models: dict[str, list[str]]  # [setting:]kind -> model folders (parse_model_specs)
    model_digests: dict[str, list[str]]
    schedules: list[Any] | None  # a preset schedule's runs; None: the generator's
    run_seed_base: int = 0  # run i's seed: run_seed_base + i (run_benchmark)

    @property
    def label(self) -> str:
        return "random schedules" if self.schedules is None else f"{self.schedule} x {self.scale:g}"

    def identity(self) -> dict[str, Any]:
        """Every input that decides the numbers (a run folder refuses another benchmark's)."""
        return {
            "plant": self.plant,
            "settings": self.settings,
            "controllers": self.controllers,
            "schedule": self.schedule,
            "scale": self.scale,
            "n": self.n,
            "seed": self.seed,
            "duration": self.duration,
            "dt": self.dt,
            "tuned": self.tuned,
            "models": {
                k: [{"path": str(p), "weights_sha256": d} for p, d in zip(v, self.model_digests[k])]
                for k, v in self.models.items()
            },
            "run_seed_base": self.run_seed_base,
        }

    def units(self) -> list[str]:
        return [f"{s}/{k}" for s in self.settings for k in self.controllers]


def plan_benchmark(
    *,
    plant: str = "b747",
    settings: Sequence[str] = ("limits",),
    controllers: Sequence[str] | None = None,
    schedule: str = "random",
    scale: float = 1.0,
    n: int | None = None,
    seed: int = 0,
    duration: float | None = None,
    dt: float = 0.01,
    tuned: str | Path | None = None,
    models: Mapping[str, Any] | None = None,
) -> BenchmarkPlan:
    """Check every input of a benchmark before any work, and return its plan.

    Arguments:
        plant: plant preset.
        settings: comparison settings, in order.
        controllers: controller kinds (default :data:`DEFAULT_PEERS`, with ``ann+lstm`` /
            ``ann+gru`` when their models are given).
        schedule: ``random`` (the generator's test split) or a preset schedule.
        scale: the preset schedule's scale (random schedules draw their own sizes).
        n: runs per controller (default 200 random schedules, 1 for a preset).
        seed: the generator's seed.
        duration: seconds per run (default 60 for random schedules, the preset's length up to 110 s).
        dt: the step.
        tuned: a tuned file (default the package's tuned.toml), checked whole.
        models: ``{component kind: model folder or folders}``, and ``{"SETTING:KIND": ...}`` for the
            models of one setting (:func:`parse_model_specs`; several folders: one model per seed).

    Raises:
        ConfigError: naming the first input that is refused (an unknown plant, setting or kind, a
            controller named twice, a model no controller uses or of the wrong network, a bad tuned
            table, a seed out of range, a size past :mod:`lstmac.core.budget`...).
    """
    check_plant(plant)
    settings = [check_setting(s) for s in settings]
    if len(set(settings)) != len(settings):
        raise ConfigError(f"the settings {', '.join(settings)} name one twice")
    models = {str(k): _folders(v) for k, v in dict(models or {}).items()}
    bad = [k for k in models if k.rpartition(":")[2] not in model_kinds()]
    if bad:
        raise ConfigError(
            f"models are given for {', '.join(bad)}, which are not kinds that run a trained model; "
            f"those are: {', '.join(model_kinds())}"
        )
    stray = [k for k in models if ":" in k and k.partition(":")[0] not in settings]
    if stray:
        raise ConfigError(f"--model {', '.join(stray)}: this benchmark runs the settings {', '.join(settings)} only")
    empty = [k for k, v in models.items() if not v]
    if empty:
        raise ConfigError(f"--model {', '.join(empty)}: no model folder given")
    model_kinds_given = {k.rpartition(":")[2] for k in models}
    if controllers is None:
        ctrls = list(DEFAULT_PEERS)
        # the compensators whose models are given
        ctrls[2:2] = [f"ann+{k}" for k in ("lstm", "gru") if k in model_kinds_given]
    else:
        ctrls = [str(c) for c in controllers]
    if not ctrls:
        raise ConfigError("no controllers given")
    dup = sorted({c for c in ctrls if ctrls.count(c) > 1})
    if dup:
        raise ConfigError(
            f"the controllers name {', '.join(dup)} twice: each would be one table row and one JSON entry"
        )
    for c in ctrls:
        parse_kind(c)
    used = {comp for c in ctrls for comp in parse_kind(c)}
    unused = [k for k in models if k.rpartition(":")[2] not in used]
    if unused:
        raise ConfigError(
            f"--model {', '.join(f'{k}={models[k][0]}' for k in unused)}: no controller of this "
            f"benchmark ({', '.join(ctrls)}) uses a "
            f"{'/'.join(sorted({k.rpartition(':')[2] for k in unused}))} model"
        )
    seed = check_seed(seed, "the generator's seed")
    for name, value in (("scale", scale), ("dt", dt)):
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float, np.integer, np.floating))
            or not math.isfinite(value)
        ):
            raise ConfigError(f"{name} must be a finite number, got {value!r}")
    if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
        raise ConfigError(f"--n must be a positive integer, got {n!r}")
    all_tuned, source = read_tuned(tuned)
    # the tuned values of the benchmarked controllers only (the run's identity holds them)
    per_setting = {s: {k: v for k, v in all_tuned.get(plant, {}).get(s, {}).items() if k in ctrls} for s in settings}
    schedules = None
    if schedule == "random":
        if scale != 1.0:
            raise ConfigError("--scale applies to a preset --schedule; random schedules draw their own sizes")
        n = 200 if n is None else int(n)
        duration = 60.0 if duration is None else duration
    else:
        base = build(controller_config(plant, "baseline", settings[0], dt=dt))
        unc = get_uncertainty(schedule, base.plant.state_names, scale=float(scale), m=base.plant.m)
        n = 1 if n is None else int(n)
        duration = min(default_duration(unc), 110.0) if duration is None else duration
        schedules = [unc]
    n_steps = steps_for(duration, dt)
    check_steps(n * (n_steps + 1), f"{n} run(s) of {n_steps + 1} steps per controller", hint="lower --n or --duration")
    digests: dict[str, list[str]] = {}
    # every controller in every setting (with each of its models) is built now: a bad tuned value,
    # a missing or mismatched model folder, a GRU folder given as an LSTM... is refused before the first run
    for s in settings:
        for c in ctrls:
            try:
                for member in _model_members(c, models_for(models, s)):
                    exp = build(controller_config(plant, c, s, tuned=per_setting[s], models=member, dt=dt))
                    del exp
            except LstmacError as exc:
                raise type(exc)(f"{c} in the {s} setting: {exc}") from None
    design = build(controller_config(plant, "baseline", settings[0], dt=dt)).design if models else None
    for k, paths in models.items():
        digests[k] = []
        for path in paths:
            try:  # with the plant's design and step: a model that reads the residual needs them
                digests[k].append(str(load_model(path, design=design, dt=dt).meta.get("weights_sha256")))
            except LstmacError as exc:
                raise ConfigError(f"--model {k}={path}: {exc}") from None
    return BenchmarkPlan(
        plant,
        settings,
        ctrls,
        schedule,
        float(scale),
        int(n),
        seed,
        float(duration),
        float(dt),
        per_setting,
        source,
        models,
        digests,
        None if schedules is None else schedules * int(n),
        RANDOM_RUN_SEED_BASE if schedules is None else seed,
    )


def run_benchmarks(
    plan: BenchmarkPlan,
    *,
    folder: RunFolder | None = None,
    progress: Callable[[str, str, int, int], None] | None = None,
    cluster: Cluster | None = None,
    on_chunk: Callable[[str, str, int, int], None] | None = None,
) -> list[BenchmarkResult]:
    """Run a plan, one setting after the other (see :func:`run_benchmark`).

    With a ``folder``, each finished controller is saved there as a unit (``<setting>/<kind>``)
    the moment it finishes, and the units a resumed folder already holds are taken back instead
    of being run again: the numbers are those of an uninterrupted run.

    Arguments:
        plan: from :func:`plan_benchmark`.
        folder: an open :class:`~lstmac.store.runfolder.RunFolder`, or None (nothing saved).
        progress: called with ``(setting, controller, index, total)`` before each controller.
        cluster: an open :class:`lstmac.experiments.cluster.Cluster` that runs each controller's schedules in chunks.
        on_chunk: with a cluster, called with ``(setting, controller, chunks finished, chunks)``.
    """
    results = []
    for setting in plan.settings:
        done: dict[str, ControllerRuns] = {}
        if folder is not None:
            for kind in plan.controllers:
                data = folder.unit(f"{setting}/{kind}")
                if data is not None:
                    done[kind] = ControllerRuns.from_dict(data)

        def save(runs: ControllerRuns, setting: str = setting) -> None:
            if folder is not None:
                folder.save_unit(f"{setting}/{runs.kind}", runs.to_dict())

        def step(kind: str, i: int, total: int, setting: str = setting) -> None:
            if progress is not None:
                progress(setting, kind, i, total)

        results.append(
            run_benchmark(
                plant=plan.plant,
                controllers=plan.controllers,
                setting=setting,
                schedules=plan.schedules,
                schedule_name=plan.label,
                n=plan.n,
                seed=plan.seed,
                duration=plan.duration,
                dt=plan.dt,
                tuned=plan.tuned[setting],
                models=models_for(plan.models, setting),
                run_seed_base=plan.run_seed_base,
                progress=step,
                done=done,
                on_controller=save,
                cluster=cluster,
                on_chunk=None if on_chunk is None else (lambda k, i, n, setting=setting: on_chunk(setting, k, i, n)),
            )
        )
    return results
