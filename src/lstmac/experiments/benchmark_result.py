"""A benchmark's numbers and how they render: :class:`ControllerRuns` (one controller's per-run metrics) and
:class:`BenchmarkResult` (every controller on the same runs: its summary, the gap to a reference, markdown,
JSON, CSV, box plots and the trade-off figure).  No computation of runs here; :mod:`lstmac.experiments.benchmark`
runs them."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lstmac._errors import LstmacError
from lstmac.core.metrics import shown
from lstmac.core.plots import plt, save_figure
from lstmac.core.units import RAD2DEG, display_unit
from lstmac.experiments.common import fmt as _fmt
from lstmac.experiments.common import markdown_table
from lstmac.store.io import to_jsonable


def fmt(x: Any, d: int = 3) -> str:
    """As :func:`lstmac.experiments.common.fmt`, with ``inf`` for a diverged statistic."""
    return "inf" if isinstance(x, float) and math.isinf(x) else _fmt(x, d)


#: below this (display units) the canceller's error is round-off, and no ratio to it is given.
ORACLE_FLOOR = 1e-9

#: the bounds, when they run: the perfect-knowledge canceller, the canceller told of each switch one sample
#: late, the bound on the information (receding horizon with a perfect model told of each switch at once), the
#: limit a measuring controller can reach (the same told one sample late) and the best input sequence with full
#: knowledge
BOUNDS = ("oracle", "oracle-measured", "mpc", "mpc-measured", "clairvoyant")
#: the bounds the tables give ratios to, with the label of their column (``x measured``: to ``mpc-measured``)
RATIO_BOUNDS = {"oracle": "oracle", "mpc": "mpc", "mpc-measured": "measured", "clairvoyant": "clairvoyant"}

#: run i of the random (generator's) schedules uses seed RANDOM_RUN_SEED_BASE + i (initial weights, sensor
#: noise); a preset schedule's run i uses ``seed + i``, as ``lstmac simulate --seed`` and the studies do
RANDOM_RUN_SEED_BASE = 10_000

#: the metrics of the table (:func:`lstmac.core.metrics.batch_metrics`' names; the tables show an angle's
#: ``_deg`` companion, :meth:`BenchmarkResult.shown`)
METRICS = ("peak_e_y", "rms_e_y", "peak_rate_u", "total_variation_u", "frac_rate_sat")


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
            {k: floats(v) for k, v in data["metrics"].items()},
            float(data["seconds"]),
            dict(data.get("config") or {}),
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
            return [quantile(vals, q)]
        idx = np.asarray(self.member)
        return [quantile(vals[idx == j], q) for j in range(len(self.members))]

    def stat(self, key: str, q: float) -> float:
        """The quantile ``q`` of ``key`` over the runs; with several models, the median over the models
        of each model's quantile (a learned row is the median over its training seeds)."""
        per = self.member_stats(key, q)
        return per[0] if len(per) == 1 else quantile(np.asarray(per), 0.5)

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

    def shown(self, metric: str) -> str:
        """The name of the column the tables show ``metric`` (a bare name, SI) in: its degrees
        (``metric_deg``) where it is an angle, else itself."""
        return shown(metric, self.controllers[0].metrics if self.controllers else ())

    def get(self, kind: str) -> ControllerRuns | None:
        return next((c for c in self.controllers if c.kind == kind), None)

    def summary(self) -> list[dict[str, Any]]:
        """Per controller: median and 90th percentile of each metric, ratios of medians to each reference
        present (:data:`RATIO_BOUNDS`: the canceller ``oracle``, the bound on the information ``mpc``, the
        measured limit ``mpc-measured`` as ``x_measured``, ``clairvoyant``)."""
        refs = [(RATIO_BOUNDS[name], self.get(name)) for name in RATIO_BOUNDS if self.get(name) is not None]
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
                    ref = ref_runs.stat(self.shown(key), 0.5)
                    val = c.stat(self.shown(key), 0.5)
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
        runs), the best first (the lowest median peak ratio).  The bounds themselves
        (:data:`BOUNDS`) are left out.  Empty when the result has no ``reference`` row.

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
            if c.kind in BOUNDS:
                continue
            row: dict[str, Any] = {"controller": c.kind}
            for key, name in (("peak_e_y", "peak"), ("rms_e_y", "rms")):
                col = self.shown(key)
                mine, base = np.asarray(c.metrics[col], dtype=float), np.asarray(ref.metrics[col], dtype=float)
                if mine.size % base.size:
                    raise ValueError(f"{c.kind}'s {mine.size} runs are not {reference}'s {base.size} per model")
                theirs = np.tile(base, mine.size // base.size)  # a learned row: each model's runs in turn
                with np.errstate(divide="ignore", invalid="ignore"):
                    ratio = np.where(np.isfinite(mine), mine / theirs, math.inf)
                row["runs"] = int(ratio.size)
                row[f"{name}_ratio_median"] = quantile(ratio, 0.5)
                row[f"{name}_ratio_p90"] = quantile(ratio, 0.9)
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
        """A result back from its :meth:`to_dict` (benchmark_*.json), to render it again.  A file written
        under the metric names before one set of names (:func:`upgrade_metrics`) is read under the new."""
        configs = data.get("config") or {}
        members = data.get("members") or {}
        runs = [
            ControllerRuns(
                kind,
                upgrade_metrics({k: floats(v) for k, v in met.items()}, data["plant"], data["units"]),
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
        refs = [RATIO_BOUNDS[name] for name in RATIO_BOUNDS if self.get(name) is not None]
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
        pk, rms, rate, tv = (self.shown(k) for k in ("peak_e_y", "rms_e_y", "peak_rate_u", "total_variation_u"))
        for r in self.summary():
            row = [
                f"`{r['controller']}`",
                f"{fmt(r[f'{pk}_median'])} / {fmt(r[f'{pk}_p90'])}",
                f"{fmt(r[f'{rms}_median'])} / {fmt(r[f'{rms}_p90'])}",
                f"{fmt(r[f'{rate}_median'], 1)} / {fmt(r[f'{rate}_p90'], 1)}",
                fmt(r[f"{tv}_median"], 1),
                fmt(r["frac_rate_sat_median"]),
                f"{r['diverged']}/{r['runs']}",
            ]
            row[3:3] = [fmt(r.get(f"{key}_x_{name}"), 2) for name in refs for key in ("peak_e_y", "rms_e_y")]
            if seeded:
                row.append(
                    ""
                    if "models" not in r
                    else f"{r['models']}: {fmt(r[f'{pk}_seed_min'])}-{fmt(r[f'{pk}_seed_max'])} / "
                    f"{fmt(r[f'{rms}_seed_min'])}-{fmt(r[f'{rms}_seed_max'])}"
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
                ("total_variation_u", f"total variation of u ({self.units['u']})"),
            ),
        ):
            col = self.shown(key)
            data = [np.asarray(c.metrics[col])[np.isfinite(c.metrics[col])] for c in self.controllers]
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


#: the batch metrics' names before one set of names -> their names now (CHANGELOG.md)
OLD_NAMES = {"peak_dudt": "peak_rate_u", "tv_u": "total_variation_u", "rate_sat": "frac_rate_sat"}


def upgrade_metrics(met: dict[str, np.ndarray], plant: str, units: Mapping[str, str]) -> dict[str, np.ndarray]:
    """Per-run metrics stored under the names before one set of names, under the names now.

    Those files held ``peak_dudt``, ``tv_u`` and ``rate_sat``, and angles in degrees under the bare
    names.  The degrees become the ``_deg`` columns, to the bit, which the tables show; the bare (SI)
    columns are derived from them (``/ RAD2DEG``: the SI a fresh run gives to within a rounding).  A
    state's error is an angle where the plant preset's unit for it is (a plant that is no longer known:
    the state columns keep their numbers under the bare names).  Metrics under the names now pass
    through unchanged.
    """
    if not any(k in met for k in OLD_NAMES):
        return met
    from lstmac.core.plant import get_plant

    angular = {"peak_e_y": units.get("y", ""), "rms_e_y": units.get("y", "")}
    angular |= {"peak_dudt": units.get("u", ""), "tv_u": units.get("u", "")}
    try:
        pl = get_plant(plant)
        for name, unit in zip(pl.state_names, pl.state_units):
            angular[f"peak_e_{name}"] = angular[f"rms_e_{name}"] = shown_unit(unit)
    except LstmacError:
        pass
    out: dict[str, np.ndarray] = {}
    for key, values in met.items():
        name = OLD_NAMES.get(key, key)
        if angular.get(key, "").startswith("deg"):
            out[name] = np.asarray(values, dtype=float) / RAD2DEG
            out[f"{name}_deg"] = values
        else:
            out[name] = values
    return out


def stat_of(row: Mapping[str, Any], metric: str, stat: str = "median") -> Any:
    """A :meth:`BenchmarkResult.summary` row's ``stat`` (``median``, ``p90``, ``seed_min``, ...) of
    ``metric`` (a bare name) in the units the tables show: its degrees where the row has them."""
    key = f"{metric}_deg_{stat}"
    return row[key] if key in row else row[f"{metric}_{stat}"]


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
    panel.  ``extra``: more points (dicts with ``label``, ``peak_e_y`` and ``total_variation_u``, in the
    units shown), in grey.
    """
    settings = list(results)
    kinds = list(dict.fromkeys(c.kind for r in results.values() for c in r.controllers))
    styles = _styles(kinds)
    fig, axes = plt.subplots(1, len(settings), figsize=(4.6 * len(settings) + 1.8, 4.4), squeeze=False)
    for ax, setting in zip(axes[0], settings):
        res = results[setting]
        rows = res.summary()
        xs = [r[f"{res.shown('total_variation_u')}_median"] for r in rows]
        ys = [r[f"{res.shown('peak_e_y')}_median"] for r in rows]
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
                ax.scatter([pt["total_variation_u"]], [pt["peak_e_y"]], marker=".", color="0.6", s=14, zorder=2)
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


def shown_unit(unit: str) -> str:
    """The unit a table shows a signal of ``unit`` in (:func:`lstmac.core.units.display_unit`)."""
    return display_unit(unit)[1]


def quantile(vals: np.ndarray, q: float) -> float:
    """The empirical quantile without interpolation, so that diverged runs (inf) stay inf."""
    return float(np.quantile(vals, q, method="inverted_cdf")) if vals.size else math.nan


def floats(v: Any) -> np.ndarray:
    """A JSON list of floats back as an array, null (a diverged run's inf) as inf."""
    return np.array([math.inf if x is None else x for x in v], dtype=float)
