"""Every controller on the same plant, schedules and metrics, in one setting (``lstmac benchmark``).

:func:`run_benchmark` builds each controller from a config (the plant's experiment preset,
the setting, the tuned settings of :mod:`lstmac.studies.tuning` and the trained model
folders), runs all its schedules as one batch through the public loop
(:meth:`~lstmac.Simulator.rollout_fn` and :func:`~lstmac.simulator.execute`), and computes
per run:

* ``peak_e_y``, ``rms_e_y``: peak and RMS of the tracked output's error (q on the b747,
  phi on wing rock), display units;
* ``peak_e_<state>``, ``rms_e_<state>`` for every plant state;
* ``peak_dudt``: peak ``|du/dt|`` of the applied input (finite differences of the samples);
* ``tv_u``: total variation of the applied input;
* ``rate_sat``: fraction of steps in rate saturation;
* ``diverged``: the run produced inf or NaN (its metrics are then inf).

:class:`BenchmarkResult` holds the per-run numbers and renders itself: the table of the
median and the 90th percentile of each metric with the ratio of the medians to the
perfect-knowledge canceller (``oracle``), markdown / JSON / CSV, box plots and the figure
of peak error against peak ``|du/dt|``.  Nothing here writes prose from anything but the
result's own numbers.
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import ConfigError
from .._jax import jax
from ..metrics import tracking_error
from ..units import RAD2DEG
from .common import fmt as _fmt
from .common import markdown_table


def fmt(x: Any, d: int = 3) -> str:
    """As :func:`lstmac.studies.common.fmt`, with ``inf`` for a diverged statistic."""
    return "inf" if isinstance(x, float) and math.isinf(x) else _fmt(x, d)

__all__ = ["BenchmarkResult", "ControllerRuns", "METRICS", "run_benchmark", "experiment_for_plant",
           "controller_config", "batch_metrics", "run_metrics"]

#: plant preset -> the experiment preset whose command, design and ANN settings it uses.
PLANT_EXPERIMENTS = {"b747": "simulate", "wing-rock": "wing_rock"}


def experiment_for_plant(plant: str) -> dict[str, Any]:
    """The experiment defaults of a plant preset (its command, LQR weights, ANN settings)."""
    from ..config import experiment_defaults  # noqa: PLC0415

    base = experiment_defaults(PLANT_EXPERIMENTS.get(plant, "simulate"))
    base = {k: v for k, v in base.items() if k not in ("uncertainty", "simulation")}
    base.setdefault("plant", {})["preset"] = plant
    return base


def controller_config(plant: str, kind: str, setting: str, *, tuned: Mapping[str, Any] | None = None,
                      models: Mapping[str, str] | None = None, dt: float = 0.01, seed: int = 0) -> Any:
    """The validated :class:`~lstmac.config.Config` of one controller in one setting.

    Arguments:
        plant: plant preset name.
        kind: controller kind (``ann``, ``ann+lstm``, ``l1``...) or ``baseline``.
        setting: ``ideal``, ``limits`` or ``real``.
        tuned: ``{kind: {component kind: settings}}`` for this plant and setting.
        models: ``{component kind: model folder}`` (``lstm``, ``gru``).
    """
    from ..config import load_config  # noqa: PLC0415
    from ..controllers.registry import parse_kind  # noqa: PLC0415

    data = experiment_for_plant(plant)
    ctrl: dict[str, Any] = dict(data.get("controller", {}))
    ctrl["kind"] = kind
    for comp, values in ((tuned or {}).get(kind) or {}).items():
        table = dict(ctrl.get(comp, {}))
        table.update(values)
        ctrl[comp] = table
    for comp in parse_kind(kind):
        if comp in (models or {}):
            table = dict(ctrl.get(comp, {}))
            table["model"] = str(models[comp])
            ctrl[comp] = table
        elif comp in ("lstm", "gru"):
            raise ConfigError(f"controller {kind} needs a trained {comp} model: give --model {comp}=DIR")
    data["controller"] = ctrl
    data["setting"] = setting
    data["seed"] = seed
    data.setdefault("simulation", {})["dt"] = dt
    return load_config(None, data, base={})


def batch_metrics(sig: Mapping[str, np.ndarray], diverged: np.ndarray, *, dt: float, C_out: np.ndarray,
                  state_names: Sequence[str], state_units: Sequence[str], input_unit: str) -> dict[str, np.ndarray]:
    """Per-run metrics of a batch of records (arrays with a leading run axis).

    The definitions are :func:`lstmac.metrics.compute_metrics`' (``peak_rate_u``,
    ``total_variation_u``, ``frac_rate_sat``), vectorised over the runs.
    """
    e = tracking_error(sig)                 # x - x_m: with sensors, e is the measured error
    u = np.asarray(sig["u"])[..., 0]
    with np.errstate(invalid="ignore", over="ignore"):
        y = e @ C_out[:, 0]
    bad = np.asarray(diverged) >= 0
    bad = bad | ~np.all(np.isfinite(e), axis=(1, 2)) | ~np.all(np.isfinite(u), axis=1)
    out_unit = state_units[int(np.argmax(np.abs(C_out[: len(state_units), 0])))]
    conv = lambda unit: RAD2DEG if unit.startswith("rad") else 1.0  # noqa: E731
    with np.errstate(invalid="ignore", over="ignore"):
        res: dict[str, np.ndarray] = {
            "peak_e_y": np.max(np.abs(y), axis=1) * conv(out_unit),
            "rms_e_y": np.sqrt(np.mean(y * y, axis=1)) * conv(out_unit),
        }
        for i, (name, unit) in enumerate(zip(state_names, state_units)):
            res[f"peak_e_{name}"] = np.max(np.abs(e[..., i]), axis=1) * conv(unit)
            res[f"rms_e_{name}"] = np.sqrt(np.mean(e[..., i] ** 2, axis=1)) * conv(unit)
        du = np.diff(u, axis=1)
        res["peak_dudt"] = np.max(np.abs(du), axis=1) / dt * conv(input_unit)
        res["tv_u"] = np.sum(np.abs(du), axis=1) * conv(input_unit)
        res["rate_sat"] = np.mean(np.asarray(sig["rate_sat"])[..., 0] != 0, axis=1)
    for key in res:
        res[key] = np.where(bad | ~np.isfinite(res[key]), np.inf, res[key])
    res["diverged"] = bad.astype(float)
    return res


def run_metrics(sig: Mapping[str, np.ndarray], diverged: Any, *, design: Any, dt: float) -> dict[str, np.ndarray]:
    """:func:`batch_metrics` of a design's plant (its output map, names and units); a single run's
    records (no run axis) are given one."""
    pl = design.plant
    if np.ndim(sig["u"]) == 2:
        sig = {k: np.asarray(v)[None] for k, v in sig.items()}
    C_out = np.zeros((design.A.shape[0], pl.s))
    C_out[: pl.n_p] = pl.C_p
    return batch_metrics(sig, np.asarray(diverged).reshape(-1), dt=dt, C_out=C_out, state_names=pl.state_names,
                         state_units=pl.state_units, input_unit=pl.input_units[0])


#: below this (display units) the canceller's error is round-off, and no ratio to it is given.
ORACLE_FLOOR = 1e-9

#: the metrics of the table: key -> (label, unit kind); unit kind "y", a state name, "u" or "".
METRICS = ("peak_e_y", "rms_e_y", "peak_dudt", "tv_u", "rate_sat")


@dataclass
class ControllerRuns:
    """One controller's per-run metrics and its wall-clock time."""

    kind: str
    metrics: dict[str, np.ndarray]
    seconds: float
    settings: dict[str, Any] = field(default_factory=dict)

    def stat(self, key: str, q: float) -> float:
        vals = np.asarray(self.metrics[key], dtype=float)
        # the empirical quantile without interpolation, so that diverged runs (inf) stay inf
        return float(np.quantile(vals, q, method="inverted_cdf")) if vals.size else math.nan

    @property
    def n_diverged(self) -> int:
        return int(np.sum(self.metrics["diverged"]))


@dataclass
class BenchmarkResult:
    """The benchmark's numbers (see the module docstring)."""

    plant: str
    setting: str
    schedule: str
    n: int
    seed: int
    run_seeds: list[int]
    duration: float
    dt: float
    output: str
    units: dict[str, str]
    controllers: list[ControllerRuns]
    rate_limit: float | None
    schedules: list[dict[str, Any]] = field(default_factory=list)
    key: str = "benchmark"

    # ----------------------------------------------------------- numbers
    def get(self, kind: str) -> ControllerRuns | None:
        return next((c for c in self.controllers if c.kind == kind), None)

    def summary(self) -> list[dict[str, Any]]:
        """Per controller: median and 90th percentile of each metric, ratios of medians to the oracle."""
        oracle = self.get("oracle")
        rows = []
        for c in self.controllers:
            row: dict[str, Any] = {"controller": c.kind, "runs": len(c.metrics["diverged"]),
                                   "diverged": c.n_diverged, "seconds": c.seconds}
            for key in c.metrics:
                if key == "diverged":
                    continue
                row[f"{key}_median"] = c.stat(key, 0.5)
                row[f"{key}_p90"] = c.stat(key, 0.9)
            if oracle is not None:
                for key in ("peak_e_y", "rms_e_y"):
                    ref = oracle.stat(key, 0.5)
                    val = c.stat(key, 0.5)
                    # without limits the canceller is exact (round-off): no ratio is meaningful
                    row[f"{key}_x_oracle"] = (None if not (math.isfinite(ref) and ref > ORACLE_FLOOR) else
                                              val / ref if math.isfinite(val) else math.inf)
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        from ..io import to_jsonable  # noqa: PLC0415

        return to_jsonable({
            "plant": self.plant, "setting": self.setting, "schedule": self.schedule, "n": self.n, "seed": self.seed,
            "run_seeds": [self.run_seeds[0], self.run_seeds[-1]] if self.run_seeds else [],
            "duration": self.duration, "dt": self.dt, "output": self.output, "units": self.units,
            "rate_limit": self.rate_limit, "summary": self.summary(),
            "settings": {c.kind: c.settings for c in self.controllers},
            "runs": {c.kind: {k: np.asarray(v).tolist() for k, v in c.metrics.items()} for c in self.controllers},
        })

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BenchmarkResult:
        """A result back from its :meth:`to_dict` (benchmark_*.json), to render it again."""
        def arr(v: Any) -> np.ndarray:
            return np.array([math.inf if x is None else x for x in v], dtype=float)

        runs = [ControllerRuns(kind, {k: arr(v) for k, v in met.items()},
                               next(r["seconds"] for r in data["summary"] if r["controller"] == kind),
                               data.get("settings", {}).get(kind, {}))
                for kind, met in data["runs"].items()]
        seeds = data.get("run_seeds") or []
        seeds = list(range(seeds[0], seeds[-1] + 1)) if seeds else []
        return cls(data["plant"], data["setting"], data["schedule"], data["n"], data["seed"], seeds, data["duration"],
                   data["dt"], data["output"], data["units"], runs, data.get("rate_limit"))

    def to_csv(self) -> str:
        """The summary table as CSV."""
        rows = self.summary()
        keys = list(dict.fromkeys(k for r in rows for k in r))
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in keys})
        return buf.getvalue()

    def runs_csv(self) -> str:
        """Every run's metrics, one row per (controller, run)."""
        buf = io.StringIO()
        keys = list(self.controllers[0].metrics) if self.controllers else []
        w = csv.writer(buf)
        w.writerow(["controller", "run", *keys])
        for c in self.controllers:
            for i in range(len(c.metrics["diverged"])):
                w.writerow([c.kind, i, *[repr(float(c.metrics[k][i])) for k in keys]])
        return buf.getvalue()

    # ------------------------------------------------------------ render
    def table_markdown(self) -> str:
        uy, uu = self.units["y"], self.units["u"]
        has_oracle = self.get("oracle") is not None
        header = ["controller", f"peak e_{self.output} ({uy}) median / p90", f"RMS e_{self.output} ({uy}) median / p90",
                  f"peak abs du/dt ({uu}/s) median / p90", f"total variation u ({uu}) median",
                  "time in rate saturation median", "diverged"]
        if has_oracle:
            header[3:3] = ["peak x oracle", "RMS x oracle"]
        rows = []
        for r in self.summary():
            row = [f"`{r['controller']}`",
                   f"{fmt(r['peak_e_y_median'])} / {fmt(r['peak_e_y_p90'])}",
                   f"{fmt(r['rms_e_y_median'])} / {fmt(r['rms_e_y_p90'])}",
                   f"{fmt(r['peak_dudt_median'], 1)} / {fmt(r['peak_dudt_p90'], 1)}",
                   fmt(r["tv_u_median"], 1), fmt(r["rate_sat_median"]), f"{r['diverged']}/{r['runs']}"]
            if has_oracle:
                row[3:3] = [fmt(r.get("peak_e_y_x_oracle"), 2), fmt(r.get("rms_e_y_x_oracle"), 2)]
            rows.append(row)
        return "\n".join(markdown_table(header, rows))

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        figures = figures or {}
        lim = "" if self.rate_limit is None else f" The actuator's rate limit is {self.rate_limit:.4g} {self.units['u']}/s."
        lines = [f"## Benchmark: {self.plant}, {self.setting} setting, {self.schedule}", "",
                 f"{self.n} run(s) of {self.duration:g} s at dt = {self.dt:g} s per controller; medians and 90th "
                 f"percentiles over the runs (empirical quantiles without interpolation; a diverged run counts as inf).{lim}", "",
                 self.table_markdown(), ""]
        if self.schedule.startswith("random"):
            lines += [f"Schedules: the generator's test split, seed {self.seed}, indices 0 to {self.n - 1} "
                      "(lstmac.studies.generator); run seeds (initial weights, sensor noise) "
                      f"{self.run_seeds[0]} to {self.run_seeds[-1]}. No learned controller was trained, tuned or "
                      "selected on them: training and tuning use the fixed training schedules only.", ""]
        times = ", ".join(f"`{c.kind}` {c.seconds:.1f} s" for c in self.controllers)
        lines += [f"Wall-clock per controller (build, compile and all runs): {times}; total "
                  f"{sum(c.seconds for c in self.controllers):.1f} s.", ""]
        for key, title in (("boxes", "Per-run distributions"), ("tradeoff", "Peak error against peak |du/dt|")):
            if key in figures:
                lines += [f"![{title}]({figures[key]})", ""]
        return "\n".join(lines)

    def plot(self, fig_dir: Path) -> dict[str, str]:
        import matplotlib.pyplot as plt  # noqa: PLC0415

        from ..plots import save_figure  # noqa: PLC0415

        fig_dir = Path(fig_dir)
        fig_dir.mkdir(parents=True, exist_ok=True)
        tag = f"{self.plant}_{self.setting}"
        names = [c.kind for c in self.controllers]
        fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
        for ax, (key, label) in zip(axes, (("peak_e_y", f"peak |e_{self.output}| ({self.units['y']})"),
                                           ("rms_e_y", f"RMS e_{self.output} ({self.units['y']})"),
                                           ("peak_dudt", f"peak |du/dt| ({self.units['u']}/s)"))):
            data = [np.asarray(c.metrics[key])[np.isfinite(c.metrics[key])] for c in self.controllers]
            ax.boxplot([d if d.size else [np.nan] for d in data], showfliers=True)
            ax.set_xticks(range(1, len(names) + 1), names, rotation=45, ha="right", fontsize=8)
            ax.set_yscale("log")
            ax.set_title(label, fontsize=9)
            if key == "peak_dudt" and self.rate_limit is not None:
                ax.axhline(self.rate_limit, color="k", ls="--", lw=0.8)
        fig.suptitle(f"{self.plant}, {self.setting}, {self.schedule} ({self.n} runs; diverged runs left out)",
                     fontsize=10)
        fig.tight_layout()
        boxes = save_figure(fig, fig_dir / f"boxes_{tag}.png")
        plt.close(fig)
        fig = tradeoff_figure({self.setting: self}, title=f"{self.plant}, {self.schedule}")
        trade = save_figure(fig, fig_dir / f"tradeoff_{tag}.png")
        plt.close(fig)
        return {"boxes": Path(boxes).name, "tradeoff": Path(trade).name}


def tradeoff_figure(results: Mapping[str, BenchmarkResult], *, extra: Sequence[dict[str, Any]] = (),
                    title: str = "") -> Any:
    """Median peak error against median peak |du/dt|: one point per controller (and per tuning in ``extra``:
    dicts with ``label``, ``peak_e_y``, ``peak_dudt``)."""
    import matplotlib.pyplot as plt  # noqa: PLC0415

    fig, ax = plt.subplots(figsize=(7, 5))
    markers = {"ideal": "o", "limits": "s", "real": "^"}
    rate = None
    for setting, res in results.items():
        for row in res.summary():
            x, y = row["peak_dudt_median"], row["peak_e_y_median"]
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            ax.scatter([x], [y], marker=markers.get(setting, "o"), s=36)
            ax.annotate(f"{row['controller']}" + ("" if len(results) == 1 else f" ({setting})"), (x, y),
                        fontsize=7, xytext=(3, 3), textcoords="offset points")
        rate = rate or res.rate_limit
        units = res.units
    for pt in extra:
        ax.scatter([pt["peak_dudt"]], [pt["peak_e_y"]], marker=".", color="0.6", s=14)
    if rate is not None:
        ax.axvline(rate, color="k", ls="--", lw=0.8, label="rate limit")
        ax.legend(fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"median peak |du/dt| ({units['u']}/s)")
    ax.set_ylabel(f"median peak |e_y| ({units['y']})")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    return fig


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
    run_seed_base: int = 10_000,
    progress: Callable[[str, int, int], None] | None = None,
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
        tuned: ``{kind: {component: settings}}`` of this plant and setting.
        models: ``{component kind: model folder}``.
        run_seed_base: run ``i`` uses seed ``run_seed_base + i`` (initial weights, noise).
        progress: called with ``(controller, index, total)`` before each controller.

    Returns:
        A :class:`BenchmarkResult`.
    """
    from ..config import build  # noqa: PLC0415
    from ..simulator import execute  # noqa: PLC0415
    from .generator import ScheduleGenerator  # noqa: PLC0415

    if not controllers:
        raise ConfigError("no controllers given")
    first = build(controller_config(plant, "baseline", setting, dt=dt))
    design = first.design
    if schedules is None:
        gen = ScheduleGenerator(design, first.reference, duration=duration)
        schedules = gen.schedules(n, seed=seed, split="test")
    schedules = list(schedules)
    run_seeds = [run_seed_base + i for i in range(len(schedules))]
    pl = first.plant
    out_idx = int(np.argmax(np.abs(pl.C_p[:, 0])))
    units = {"y": _display(pl.state_units[out_idx]), "u": _display(pl.input_units[0])}
    act = first.actuator
    rate = None
    runs = []
    for i, kind in enumerate(controllers):
        if progress is not None:
            progress(kind, i, len(controllers))
        t0 = time.perf_counter()
        cfg = controller_config(plant, kind, setting, tuned=tuned, models=models, dt=dt)
        exp = build(cfg)
        act = exp.actuator
        fn, rruns = exp.simulator.rollout_fn(schedules, duration=duration, seeds=run_seeds,
                                             record=("x", "x_m", "u", "rate_sat"))
        traj = execute(fn, rruns)
        sig, _ = traj.to_numpy()
        met = run_metrics(sig, traj.diverged_step, design=exp.design, dt=dt)
        settings = {k: cfg.controller.component_config(k).model_dump(mode="json") for k in cfg.controller.components()}
        runs.append(ControllerRuns(kind, met, time.perf_counter() - t0, settings))
        del traj, sig, fn, rruns, exp
        jax.clear_caches()      # no other controller reuses this one's compiled loop: free it
    rate_max = getattr(act, "rate_max", None)
    if rate_max is not None and np.all(np.isfinite(np.asarray(rate_max))):
        rate = float(np.asarray(rate_max)[0]) * (RAD2DEG if pl.input_units[0].startswith("rad") else 1.0)
    summ = [] if not schedule_name.startswith("random") else [u.summary() for u in schedules[:5]]
    return BenchmarkResult(plant, setting, schedule_name, len(schedules), seed, run_seeds, duration, dt,
                           pl.output_names[0], units, runs, rate, summ)


def _display(unit: str) -> str:
    return "deg" + unit[3:] if unit.startswith("rad") else unit


# ------------------------------------------------------------------ files
def tuned_settings(plant: str, setting: str, path: str | Path | None = None) -> dict[str, Any]:
    """The tuned settings ``{kind: {component: settings}}`` of a plant and setting.

    From ``path`` (a TOML file written by ``lstmac tune``), else from the package's
    ``lstmac/experiments/tuned.toml`` (the values measured in docs/benchmark.md); ``{}``
    where nothing was tuned.
    """
    import tomllib  # noqa: PLC0415
    from importlib import resources  # noqa: PLC0415

    if path is None:
        text = resources.files("lstmac").joinpath("experiments", "tuned.toml").read_text()
        source = "lstmac/experiments/tuned.toml"
    else:
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ConfigError(f"cannot read the tuned settings {path}: {exc.strerror or exc}") from None
        source = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed tuned settings {source}: {exc}") from None
    found = data.get(plant, {})
    found = found.get(setting, {}) if isinstance(found, dict) else None
    if not isinstance(found, dict) or not all(isinstance(t, dict) for t in found.values()):
        raise ConfigError(f"{source}: [{plant}.{setting}] must be a table of controller kinds, each a table of "
                          "component tables")
    return {kind: {comp: dict(v) for comp, v in tables.items() if isinstance(v, dict)}
            for kind, tables in found.items()}


def save_benchmark(results: Sequence[BenchmarkResult], out: str | Path, *, meta: Mapping[str, Any] | None = None,
                   run_json: bool = True) -> Path:
    """Write the tables (markdown, JSON, CSV), per-run CSV, figures, report.md and run.json into ``out``
    (``run_json=False`` keeps an existing run.json: a re-render does not change what produced the numbers)."""
    import matplotlib.pyplot as plt  # noqa: PLC0415

    from ..io import atomic_write_text, run_metadata, write_json  # noqa: PLC0415
    from ..plots import save_figure  # noqa: PLC0415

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
        sections.append(f"![Peak error against peak |du/dt|, every setting](figures/{Path(name).name})\n")
    total = sum(c.seconds for r in results for c in r.controllers)
    head = [f"# lstmac benchmark: {results[0].plant}, {results[0].schedule}", "",
            f"Settings: {', '.join(r.setting for r in results)}; wall-clock {total:.1f} s in all.", ""]
    atomic_write_text(out / "report.md", "\n".join(head + sections))
    if run_json or not (out / "run.json").exists():
        write_json(out / "run.json", run_metadata(seed=results[0].seed, total_s=total, **dict(meta or {})))
    return out / "report.md"
