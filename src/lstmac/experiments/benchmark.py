"""Every controller on the same plant, schedules and metrics, in one setting (``lstmac benchmark``).

:func:`run_benchmark` builds each controller from a config (the plant's experiment preset,
the setting, the tuned values of :mod:`lstmac.experiments.tuning` and the trained model
folders), runs all its schedules as one batch through the public loop
(:meth:`~lstmac.Simulator.rollout_fn` and :func:`~lstmac.core.simulator.execute`), and computes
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
of peak error against the total variation of u.  Nothing here writes prose from anything but
the result's own numbers.

:func:`plan_benchmark` checks every input of a benchmark (plant, settings, controllers, tuned
file, model folders, schedule, sizes) before any work and returns a :class:`BenchmarkPlan`;
:func:`run_benchmarks` runs a plan setting by setting, saving each finished controller as a
unit of its :class:`~lstmac.store.runfolder.RunFolder`, so that an interrupted benchmark resumes.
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

from lstmac._errors import ConfigError, LstmacError
from lstmac._jax import jax
from lstmac.config.assembly import build, default_duration
from lstmac.controllers.registry import model_kinds, parse_kind
from lstmac.core.budget import check_seed, check_steps
from lstmac.core.generator import ScheduleGenerator
from lstmac.core.plots import plt, save_figure
from lstmac.core.simulator import execute, steps_for
from lstmac.core.uncertainty import get_uncertainty
from lstmac.core.units import RAD2DEG
from lstmac.experiments.common import fmt as _fmt
from lstmac.experiments.common import markdown_table
from lstmac.experiments.setup import (
    METRIC_SIGNALS,
    batch_metrics,
    check_plant,
    check_setting,
    controller_config,
    run_metrics,
)
from lstmac.experiments.tuned import read_tuned, tuned_tables
from lstmac.store.io import atomic_write_text, run_metadata, to_jsonable, write_json
from lstmac.store.model import load_model
from lstmac.store.runfolder import RunFolder


def fmt(x: Any, d: int = 3) -> str:
    """As :func:`lstmac.experiments.common.fmt`, with ``inf`` for a diverged statistic."""
    return "inf" if isinstance(x, float) and math.isinf(x) else _fmt(x, d)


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
    "parse_model_specs",
    "expand_model_dirs",
    "models_for",
    "controller_settings",
    "unchanged_runs",
    "DEFAULT_PEERS",
    "BENCHMARK_OUTPUTS",
    "REFERENCES",
    "RATIO_REFERENCES",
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

#: below this (display units) the canceller's error is round-off, and no ratio to it is given.
ORACLE_FLOOR = 1e-9

#: the references, when they run: the perfect-knowledge canceller, the canceller told of each switch one sample
#: late, the bound on the information (receding horizon with a perfect model told of each switch at once), the
#: limit a measuring controller can reach (the same told one sample late) and the best input sequence with full
#: knowledge
REFERENCES = ("oracle", "oracle-measured", "mpc", "mpc-measured", "clairvoyant")
#: the references the tables give ratios to, with the label of their column (``x measured``: to ``mpc-measured``)
RATIO_REFERENCES = {"oracle": "oracle", "mpc": "mpc", "mpc-measured": "measured", "clairvoyant": "clairvoyant"}

#: run i of the random (generator's) schedules uses seed RANDOM_RUN_SEED_BASE + i (initial weights, sensor
#: noise); a preset schedule's run i uses ``seed + i``, as ``lstmac simulate --seed`` and the studies do
RANDOM_RUN_SEED_BASE = 10_000

#: the metrics of the table: key -> (label, unit kind); unit kind "y", a state name, "u" or "".
METRICS = ("peak_e_y", "rms_e_y", "peak_dudt", "tv_u", "rate_sat")


@dataclass
class ControllerRuns:
    """One controller's per-run metrics, its wall-clock time and the config of its components."""

    kind: str
    metrics: dict[str, np.ndarray]
    seconds: float
    config: dict[str, Any] = field(default_factory=dict)
    #: a learned controller run with several trained models (one per training seed): each model's
    #: label (its folder) and, per run, the index of the model it ran with; empty for one model
    members: list[str] = field(default_factory=list)
    member: np.ndarray | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (a diverged run's inf is null; :meth:`from_dict` reads it back as inf)."""
        data = {
            "kind": self.kind,
            "seconds": self.seconds,
            "config": self.config,
            "metrics": {k: np.asarray(v).tolist() for k, v in self.metrics.items()},
        }
        if self.members:
            data["members"] = {"labels": list(self.members), "index": np.asarray(self.member).tolist()}
        return to_jsonable(data)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> ControllerRuns:
        mem = data.get("members") or {}
        return cls(
            str(data["kind"]),
            {k: _floats(v) for k, v in data["metrics"].items()},
            float(data["seconds"]),
            dict(data.get("config") or data.get("settings") or {}),
            list(mem.get("labels", [])),
            None if not mem else np.asarray(mem["index"], dtype=int),
        )

    @property
    def n_members(self) -> int:
        """How many trained models the runs are spread over (1 for every controller without)."""
        return max(len(self.members), 1)

    def member_stats(self, key: str, q: float) -> list[float]:
        """The quantile ``q`` of ``key`` over each model's runs, one value per model."""
        vals = np.asarray(self.metrics[key], dtype=float)
        if len(self.members) < 2:
            return [_quantile(vals, q)]
        idx = np.asarray(self.member)
        return [_quantile(vals[idx == j], q) for j in range(len(self.members))]

    def stat(self, key: str, q: float) -> float:
        """The quantile ``q`` of ``key`` over the runs; with several models, the median over the models
        of each model's quantile (a learned row is the median over its training seeds)."""
        per = self.member_stats(key, q)
        return per[0] if len(per) == 1 else _quantile(np.asarray(per), 0.5)

    def spread(self, key: str) -> tuple[float, float] | None:
        """The lowest and highest per-model median of ``key`` (None for a single model)."""
        if len(self.members) < 2:
            return None
        per = self.member_stats(key, 0.5)
        return min(per), max(per)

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
    def subset(self, indices: Sequence[int], *, schedule: str | None = None) -> BenchmarkResult:
        """The same result over the runs ``indices`` only (of every model of a learned row)."""
        idx = np.asarray(indices, dtype=int)
        n = self.n
        runs = []
        for c in self.controllers:
            take = idx if not c.members else np.concatenate([j * n + idx for j in range(len(c.members))])
            runs.append(
                ControllerRuns(
                    c.kind,
                    {k: np.asarray(v)[take] for k, v in c.metrics.items()},
                    c.seconds,
                    c.config,
                    list(c.members),
                    None if c.member is None else np.asarray(c.member)[take],
                )
            )
        seeds = [self.run_seeds[i] for i in idx] if self.run_seeds else []
        return BenchmarkResult(
            self.plant,
            self.setting,
            schedule or f"{self.schedule} (runs {idx.tolist()})",
            len(idx),
            self.seed,
            seeds,
            self.duration,
            self.dt,
            self.output,
            self.units,
            runs,
            self.rate_limit,
            [],
            self.key,
        )

    def get(self, kind: str) -> ControllerRuns | None:
        return next((c for c in self.controllers if c.kind == kind), None)

    def summary(self) -> list[dict[str, Any]]:
        """Per controller: median and 90th percentile of each metric, ratios of medians to each reference
        present (:data:`RATIO_REFERENCES`: the canceller ``oracle``, the bound on the information ``mpc``, the
        measured limit ``mpc-measured`` as ``x_measured``, ``clairvoyant``)."""
        refs = [(RATIO_REFERENCES[name], self.get(name)) for name in RATIO_REFERENCES if self.get(name) is not None]
        rows = []
        for c in self.controllers:
            row: dict[str, Any] = {
                "controller": c.kind,
                "runs": len(c.metrics["diverged"]),
                "diverged": c.n_diverged,
                "seconds": c.seconds,
            }
            if c.members:
                row["models"] = c.n_members
            for key in c.metrics:
                if key == "diverged":
                    continue
                row[f"{key}_median"] = c.stat(key, 0.5)
                row[f"{key}_p90"] = c.stat(key, 0.9)
                spread = c.spread(key)
                if spread is not None:
                    row[f"{key}_seed_min"], row[f"{key}_seed_max"] = spread
            for name, ref_runs in refs:
                for key in ("peak_e_y", "rms_e_y"):
                    ref = ref_runs.stat(key, 0.5)
                    val = c.stat(key, 0.5)
                    # without limits the canceller is exact (round-off): no ratio is meaningful
                    row[f"{key}_x_{name}"] = (
                        None
                        if not (math.isfinite(ref) and ref > ORACLE_FLOOR)
                        else val / ref
                        if math.isfinite(val)
                        else math.inf
                    )
            rows.append(row)
        return rows

    def gap(self, reference: str = "mpc-measured") -> list[dict[str, Any]]:
        """What each controller leaves to a reference on the same runs: per run the ratio of its peak and
        RMS e_y to the reference's, their median and 90th percentile (a learned row: over every model's
        runs), the best first (the lowest median peak ratio).  The references themselves
        (:data:`REFERENCES`) are left out.  Empty when the result has no ``reference`` row.

        Arguments:
            reference: the kind the ratios are to (default ``mpc-measured``, the measured limit).

        Returns:
            One dict per controller: ``controller``, ``runs``, ``peak_ratio_median``, ``peak_ratio_p90``,
            ``rms_ratio_median``, ``rms_ratio_p90`` (inf where the controller diverged).
        """
        ref = self.get(reference)
        if ref is None:
            return []
        rows = []
        for c in self.controllers:
            if c.kind in REFERENCES:
                continue
            row: dict[str, Any] = {"controller": c.kind}
            for key, name in (("peak_e_y", "peak"), ("rms_e_y", "rms")):
                mine, base = np.asarray(c.metrics[key], dtype=float), np.asarray(ref.metrics[key], dtype=float)
                if mine.size % base.size:
                    raise ValueError(f"{c.kind}'s {mine.size} runs are not {reference}'s {base.size} per model")
                theirs = np.tile(base, mine.size // base.size)  # a learned row: each model's runs in turn
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio = np.where(np.isfinite(mine), mine / theirs, math.inf)
                row["runs"] = int(ratio.size)
                row[f"{name}_ratio_median"] = _quantile(ratio, 0.5)
                row[f"{name}_ratio_p90"] = _quantile(ratio, 0.9)
            rows.append(row)
        return sorted(rows, key=lambda r: (r["peak_ratio_median"], r["peak_ratio_p90"]))

    def to_dict(self) -> dict[str, Any]:
        return to_jsonable(
            {
                "plant": self.plant,
                "setting": self.setting,
                "schedule": self.schedule,
                "n": self.n,
                "seed": self.seed,
                "run_seeds": (
                    [self.run_seeds[0], self.run_seeds[-1]]
                    if self.run_seeds and self.run_seeds == list(range(self.run_seeds[0], self.run_seeds[-1] + 1))
                    else list(self.run_seeds)
                ),  # a range: its ends
                "duration": self.duration,
                "dt": self.dt,
                "output": self.output,
                "units": self.units,
                "rate_limit": self.rate_limit,
                "summary": self.summary(),
                "config": {c.kind: c.config for c in self.controllers},
                "runs": {c.kind: {k: np.asarray(v).tolist() for k, v in c.metrics.items()} for c in self.controllers},
                **(
                    {
                        "members": {
                            c.kind: {"labels": c.members, "index": np.asarray(c.member).tolist()}
                            for c in self.controllers
                            if c.members
                        }
                    }
                    if any(c.members for c in self.controllers)
                    else {}
                ),
            }
        )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> BenchmarkResult:
        """A result back from its :meth:`to_dict` (benchmark_*.json), to render it again."""
        configs = data.get("config") or data.get("settings") or {}  # "settings" before lstmac 0.1's issue 17
        members = data.get("members") or {}
        runs = [
            ControllerRuns(
                kind,
                {k: _floats(v) for k, v in met.items()},
                next(r["seconds"] for r in data["summary"] if r["controller"] == kind),
                configs.get(kind, {}),
                list(members.get(kind, {}).get("labels", [])),
                np.asarray(members[kind]["index"], dtype=int) if kind in members else None,
            )
            for kind, met in data["runs"].items()
        ]
        seeds = data.get("run_seeds") or []
        if seeds and len(seeds) != data["n"]:
            seeds = list(range(seeds[0], seeds[-1] + 1))
        return cls(
            data["plant"],
            data["setting"],
            data["schedule"],
            data["n"],
            data["seed"],
            seeds,
            data["duration"],
            data["dt"],
            data["output"],
            data["units"],
            runs,
            data.get("rate_limit"),
        )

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
        with_models = any(c.members for c in self.controllers)
        w = csv.writer(buf)
        w.writerow(["controller", "run", *(["model"] if with_models else []), *keys])
        for c in self.controllers:
            for i in range(len(c.metrics["diverged"])):
                model = [c.members[int(c.member[i])] if c.members else ""] if with_models else []
                w.writerow([c.kind, i, *model, *[repr(float(c.metrics[k][i])) for k in keys]])
        return buf.getvalue()

    # ------------------------------------------------------------ render
    def table_markdown(self) -> str:
        uy, uu = self.units["y"], self.units["u"]
        refs = [RATIO_REFERENCES[name] for name in RATIO_REFERENCES if self.get(name) is not None]
        header = [
            "controller",
            f"peak e_{self.output} ({uy}) median / p90",
            f"RMS e_{self.output} ({uy}) median / p90",
            f"peak abs du/dt ({uu}/s) median / p90",
            f"total variation u ({uu}) median",
            "time in rate saturation median",
            "diverged",
        ]
        header[3:3] = [f"{what} x {name}" for name in refs for what in ("peak", "RMS")]
        seeded = any(c.members for c in self.controllers)
        if seeded:
            header.append(f"models: peak / RMS e_{self.output} over the models (min-max of their medians)")
        rows = []
        for r in self.summary():
            row = [
                f"`{r['controller']}`",
                f"{fmt(r['peak_e_y_median'])} / {fmt(r['peak_e_y_p90'])}",
                f"{fmt(r['rms_e_y_median'])} / {fmt(r['rms_e_y_p90'])}",
                f"{fmt(r['peak_dudt_median'], 1)} / {fmt(r['peak_dudt_p90'], 1)}",
                fmt(r["tv_u_median"], 1),
                fmt(r["rate_sat_median"]),
                f"{r['diverged']}/{r['runs']}",
            ]
            row[3:3] = [fmt(r.get(f"{key}_x_{name}"), 2) for name in refs for key in ("peak_e_y", "rms_e_y")]
            if seeded:
                row.append(
                    ""
                    if "models" not in r
                    else f"{r['models']}: {fmt(r['peak_e_y_seed_min'])}-{fmt(r['peak_e_y_seed_max'])} / "
                    f"{fmt(r['rms_e_y_seed_min'])}-{fmt(r['rms_e_y_seed_max'])}"
                )
            rows.append(row)
        return "\n".join(markdown_table(header, rows))

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        figures = figures or {}
        lim = (
            ""
            if self.rate_limit is None
            else f" The actuator's rate limit is {self.rate_limit:.4g} {self.units['u']}/s."
        )
        lines = [
            f"## Benchmark: {self.plant}, {self.setting} setting, {self.schedule}",
            "",
            f"{self.n} run(s) of {self.duration:g} s at dt = {self.dt:g} s per controller; medians and 90th "
            f"percentiles over the runs (empirical quantiles without interpolation; a diverged run counts as inf).{lim}"
            + (
                " A row run with several trained models (one per training seed) gives the median over the models "
                "of each model's median and 90th percentile, and the models' spread; its diverged count is over "
                "all its runs."
                if any(c.members for c in self.controllers)
                else ""
            ),
            "",
            self.table_markdown(),
            "",
        ]
        if self.schedule.startswith("random"):
            lines += [
                f"Schedules: the generator's test split, seed {self.seed}, indices 0 to {self.n - 1} "
                "(lstmac.core.generator); run seeds (initial weights, sensor noise) "
                f"{self.run_seeds[0]} to {self.run_seeds[-1]}. No learned controller was trained, tuned or "
                "selected on them: training and tuning use the fixed training schedules only.",
                "",
            ]
        elif self.run_seeds and self.run_seeds == list(range(self.run_seeds[0], self.run_seeds[-1] + 1)):
            lines += [
                f"Run seeds (initial weights, sensor noise) {self.run_seeds[0]} to {self.run_seeds[-1]}: run 0 is "
                f"`lstmac simulate --seed {self.run_seeds[0]}`'s run.",
                "",
            ]
        elif self.run_seeds:
            lines += [f"Run seeds (initial weights, sensor noise): {', '.join(map(str, self.run_seeds))}.", ""]
        times = ", ".join(f"`{c.kind}` {c.seconds:.1f} s" for c in self.controllers)
        lines += [
            f"Wall-clock per controller (build, compile and all runs): {times}; total "
            f"{sum(c.seconds for c in self.controllers):.1f} s.",
            "",
        ]
        for key, title in (("boxes", "Per-run distributions"), ("tradeoff", "Peak error against peak |du/dt|")):
            if key in figures:
                lines += [f"![{title}]({figures[key]})", ""]
        return "\n".join(lines)

    def plot(self, fig_dir: Path) -> dict[str, str]:
        """Write the box plots (peak and RMS error, total variation of u; the number of diverged runs
        under each controller's label) and the trade-off figure; return their file names."""
        fig_dir = Path(fig_dir)
        fig_dir.mkdir(parents=True, exist_ok=True)
        tag = f"{self.plant}_{self.setting}"
        names = [f"{c.kind}\n({c.n_diverged} diverged)" if c.n_diverged else c.kind for c in self.controllers]
        fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
        for ax, (key, label) in zip(
            axes,
            (
                ("peak_e_y", f"peak |e_{self.output}| ({self.units['y']})"),
                ("rms_e_y", f"RMS e_{self.output} ({self.units['y']})"),
                ("tv_u", f"total variation of u ({self.units['u']})"),
            ),
        ):
            data = [np.asarray(c.metrics[key])[np.isfinite(c.metrics[key])] for c in self.controllers]
            floor = _floor([v for d in data for v in d])
            # an exact zero (the canceller without limits) is drawn on the floor line, marked
            ax.boxplot([np.maximum(d, floor) if d.size else [np.nan] for d in data], showfliers=True)
            if any(np.any(d <= ORACLE_FLOOR) for d in data):
                ax.axhline(floor, color="0.5", ls=":", lw=0.8)
                ax.annotate(
                    f"exact (<= {ORACLE_FLOOR:g})",
                    (0.01, floor),
                    xycoords=("axes fraction", "data"),
                    xytext=(0, 3),
                    textcoords="offset points",
                    fontsize=7,
                    color="0.4",
                )
            ax.set_xticks(range(1, len(names) + 1), names, rotation=45, ha="right", fontsize=8)
            ax.set_yscale("log")
            ax.set_title(label, fontsize=9)
        total = sum(c.n_diverged for c in self.controllers)
        fig.suptitle(
            f"{self.plant}, {self.setting}, {self.schedule} ({self.n} runs per controller; "
            + (
                f"{total} diverged runs left out of the boxes, counted under the labels)" if total else "none diverged)"
            ),
            fontsize=10,
        )
        fig.tight_layout()
        boxes = save_figure(fig, fig_dir / f"boxes_{tag}.png")
        plt.close(fig)
        fig = tradeoff_figure({self.setting: self}, title=f"{self.plant}, {self.schedule}")
        trade = save_figure(fig, fig_dir / f"tradeoff_{tag}.png")
        plt.close(fig)
        return {"boxes": Path(boxes).name, "tradeoff": Path(trade).name}


def _floor(values: Sequence[float]) -> float:
    """Where an exact zero is drawn on a log axis: a third of the smallest value above
    :data:`ORACLE_FLOOR` (1e-3 if there is none)."""
    above = [v for v in values if math.isfinite(v) and v > ORACLE_FLOOR]
    return min(above) / 3.0 if above else 1e-3


#: one colour and marker per controller kind, the same in every panel and figure
_STYLE_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h", "p")


def _styles(kinds: Sequence[str]) -> dict[str, tuple[Any, str]]:
    cmap = plt.get_cmap("tab10" if len(kinds) <= 10 else "tab20")
    return {k: (cmap(i % cmap.N), _STYLE_MARKERS[i % len(_STYLE_MARKERS)]) for i, k in enumerate(kinds)}


def tradeoff_figure(
    results: Mapping[str, BenchmarkResult], *, extra: Sequence[dict[str, Any]] = (), title: str = ""
) -> Any:
    """Median peak error against the median total variation of u: one panel per setting, one point
    per controller, in one colour and marker per controller named in one legend (no labels on the
    points, so none overlap).

    Under the actuator limits every controller sits at the rate limit, so peak |du/dt| no longer
    separates them; the total variation of u, the input's whole travel, still does.  A median at
    or below :data:`ORACLE_FLOOR` (the exact canceller without limits) is drawn on a marked floor
    line instead of at its round-off value; a diverged median is not drawn and is named in its
    panel.  ``extra``: more points (dicts with ``label``, ``peak_e_y`` and ``tv_u``), in grey.
    """
    settings = list(results)
    kinds = list(dict.fromkeys(c.kind for r in results.values() for c in r.controllers))
    styles = _styles(kinds)
    fig, axes = plt.subplots(1, len(settings), figsize=(4.6 * len(settings) + 1.8, 4.4), squeeze=False)
    for ax, setting in zip(axes[0], settings):
        res = results[setting]
        rows = res.summary()
        xs = [r["tv_u_median"] for r in rows]
        ys = [r["peak_e_y_median"] for r in rows]
        x_floor, y_floor = _floor(xs), _floor(ys)
        hidden = []
        for r, x, y in zip(rows, xs, ys):
            if not (math.isfinite(x) and math.isfinite(y)):
                hidden.append(r["controller"])
                continue
            colour, marker = styles[r["controller"]]
            on_floor = y <= ORACLE_FLOOR or x <= ORACLE_FLOOR
            ax.scatter(
                [max(x, x_floor) if x <= ORACLE_FLOOR else x],
                [max(y, y_floor) if y <= ORACLE_FLOOR else y],
                color=colour,
                marker=marker,
                s=48,
                edgecolors="k" if on_floor else "none",
                linewidths=1.2 if on_floor else 0.0,
                zorder=3,
            )
        if any(y <= ORACLE_FLOOR for y in ys if math.isfinite(y)):
            ax.axhline(y_floor, color="0.5", ls=":", lw=0.8)
            ax.annotate(
                f"exact: peak error <= {ORACLE_FLOOR:g}",
                (0.01, y_floor),
                xycoords=("axes fraction", "data"),
                xytext=(0, 3),
                textcoords="offset points",
                fontsize=7,
                color="0.4",
            )
        for pt in extra:
            if pt.get("setting", setting) == setting:
                ax.scatter([pt["tv_u"]], [pt["peak_e_y"]], marker=".", color="0.6", s=14, zorder=2)
        if hidden:
            ax.annotate(
                "median diverged: " + ", ".join(hidden),
                (0.01, 0.99),
                xycoords="axes fraction",
                va="top",
                fontsize=7,
                color="0.3",
            )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.tick_params(which="minor", labelsize=6)  # a range under a decade labels its minor ticks
        ax.set_xlabel(f"median total variation of u ({res.units['u']})")
        ax.set_ylabel(f"median peak |e_{res.output}| ({res.units['y']})")
        lim = "" if res.rate_limit is None else f", rate limit {res.rate_limit:.3g} {res.units['u']}/s"
        ax.set_title(f"{setting}{lim}", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    handles = [plt.Line2D([], [], color=styles[k][0], marker=styles[k][1], ls="", markersize=7, label=k) for k in kinds]
    fig.legend(handles=handles, loc="center right", fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1 - 1.6 / fig.get_figwidth(), 1))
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
    run_seed_base: int | None = None,
    run_seeds: Sequence[int] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    done: Mapping[str, ControllerRuns] | None = None,
    on_controller: Callable[[ControllerRuns], None] | None = None,
    cluster: Any = None,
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
    units = {"y": _display(pl.state_units[out_idx]), "u": _display(pl.input_units[0])}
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
        config = _settings_of(cfg)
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
        rate = float(np.asarray(rate_max)[0]) * (RAD2DEG if pl.input_units[0].startswith("rad") else 1.0)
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
    cluster: Any,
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


def _display(unit: str) -> str:
    return "deg" + unit[3:] if unit.startswith("rad") else unit


# ------------------------------------------------------------------ files
def _quantile(vals: np.ndarray, q: float) -> float:
    """The empirical quantile without interpolation, so that diverged runs (inf) stay inf."""
    return float(np.quantile(vals, q, method="inverted_cdf")) if vals.size else math.nan


def _floats(v: Any) -> np.ndarray:
    """A JSON list of floats back as an array, null (a diverged run's inf) as inf."""
    return np.array([math.inf if x is None else x for x in v], dtype=float)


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


def _settings_of(cfg: Any) -> dict[str, Any]:
    """A built controller's resolved component settings, as a row of a benchmark records them."""
    return {k: cfg.controller.component_config(k).model_dump(mode="json") for k in cfg.controller.components()}


def controller_settings(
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
    config = _settings_of(controller_config(plant, kind, setting, tuned=tuned, models=members[-1], dt=dt))
    return config, (_member_labels(members) if len(members) > 1 else [])


def _member_labels(members: Sequence[Mapping[str, str]]) -> list[str]:
    """Each trained model's label (its folder), as ``ControllerRuns.members`` records them."""
    return [next(iter(m.values())) for m in members]


def unchanged_runs(
    saved: BenchmarkResult,
    *,
    tuned: Mapping[str, Any] | None = None,
    models: Mapping[str, Any] | None = None,
    run_seeds: Sequence[int] | None = None,
) -> dict[str, ControllerRuns]:
    """The rows of a saved benchmark that would be the same if run again: those whose controller
    runs with the same settings and models (:func:`controller_settings`), on the same runs.  Pass
    them as ``done`` to :func:`run_benchmark` to run only what changed (a new tuned table).

    Arguments:
        saved: the earlier result.
        tuned, models: what the new run would use (as for :func:`run_benchmark`).
        run_seeds: the new run's seeds; they must equal the saved ones, or nothing is kept.
    """
    if run_seeds is not None and [int(s) for s in run_seeds] != [int(s) for s in saved.run_seeds]:
        return {}
    keep = {}
    for runs in saved.controllers:
        config, labels = controller_settings(
            saved.plant, runs.kind, saved.setting, tuned=tuned, models=models, dt=saved.dt
        )
        if to_jsonable(config) == to_jsonable(runs.config) and labels == list(runs.members):
            keep[runs.kind] = runs
    return keep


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
    for k, paths in models.items():
        digests[k] = []
        for path in paths:
            try:
                digests[k].append(str(load_model(path).meta.get("weights_sha256")))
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
    cluster: Any = None,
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
