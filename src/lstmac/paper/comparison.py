"""The paper's main comparison (Section IV, Figs 4-9): ANN only against ANN + LSTM on f_test.

:func:`paper_comparison` turns an :class:`~lstmac.paper.evaluation.Evaluation` and the training
run into a :class:`PaperComparison`: the median / worst / per-seed tables with the
improvement ratios, the reproduction's targets, the per-segment check over 0-110 s, the
oscillation counts and the training summary.  Its ``to_markdown`` writes the report
sections, ``plot`` Figs 4-9 and the learning curves, ``to_dict`` comparison.json.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from lstmac.core.plots import (
    plot_controls,
    plot_errors,
    plot_learning_curves,
    plot_tracking,
    save_figure,
)
from lstmac.experiments.common import figure_block, fmt, markdown_table, pct
from lstmac.paper.evaluation import Evaluation, summarise_seeds

__all__ = [
    "PaperComparison",
    "RunSetup",
    "paper_comparison",
    "check_targets",
    "segment_check",
    "TARGETS",
    "KEYS",
    "METRIC_NAMES",
]

# The reproduction's targets on the large test over 0-60 s (median over seeds / worst seed).
TARGETS = {
    "peak_e_q_deg": {"improvement": 0.65, "worst_max": 0.55},
    "rms_e_q_deg": {"improvement": 0.85},
    "peak_e_alpha_deg": {"improvement": 0.75, "worst_max": 0.15},
}
KEYS = (
    "peak_e_q_deg",
    "rms_e_q_deg",
    "peak_e_alpha_deg",
    "rms_e_alpha_deg",
    "peak_rate_u_deg",
    "total_variation_u_deg",
    "rms_f_tilde",
    "rms_residual",
    "rms_u_lstm_deg",
    "frac_rate_sat",
    "frac_mag_sat",
)
METRIC_NAMES = {
    "peak_e_q_deg": "peak abs(e_q) [deg/s]",
    "rms_e_q_deg": "RMS e_q [deg/s]",
    "peak_e_alpha_deg": "peak abs(e_alpha) [deg]",
    "rms_e_alpha_deg": "RMS e_alpha [deg]",
    "peak_rate_u_deg": "peak abs(du/dt) applied [deg/s]",
    "total_variation_u_deg": "total variation of u [deg]",
    "rms_f_tilde": "RMS f - f_hat [rad]",
    "rms_residual": "RMS uncancelled f + adaptive parts [rad]",
    "rms_u_lstm_deg": "RMS u_lstm [deg]",
    "frac_rate_sat": "time in rate saturation",
    "frac_mag_sat": "time in magnitude saturation",
}
#: a segment ratio above 1 + this fails the 0-110 s check
SEGMENT_TOLERANCE = 0.10


@dataclass
class RunSetup:
    """What the report's header states about the run (from the config and the training)."""

    plant: str
    n_hidden: int
    F: Any
    G: Any
    hidden_size: int
    dt: float
    method: str
    episodes: int
    ramp_episodes: int
    scales: list[float]
    seeds: list[int]
    train_seconds: float
    normalisation_runs: int
    e_min: list[float]
    e_max: list[float]
    val_scales: list[float]
    val_random: int

    def to_dict(self) -> dict[str, Any]:
        return dict(vars(self))


def check_targets(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The reproduction's targets on the large test over 0-60 s, with pass/fail."""
    rows = summary["large"]["0-60"]
    out = []
    for key, tgt in TARGETS.items():
        row = rows[key]
        out.append(
            {
                "metric": key,
                "target": f">= {100 * tgt['improvement']:.0f} % lower (median)",
                "value": row["improvement_median"],
                "pass": bool(row["improvement_median"] >= tgt["improvement"]),
            }
        )
        if "worst_max" in tgt:
            out.append(
                {
                    "metric": key,
                    "target": f"worst seed <= {tgt['worst_max']}",
                    "value": row["worst"],
                    "pass": bool(row["worst"] <= tgt["worst_max"]),
                }
            )
    return out


def segment_check(
    ev_metrics: Mapping[str, Any], labels: Sequence[str], *, tolerance: float = SEGMENT_TOLERANCE
) -> dict[str, Any]:
    """Over 0-110 s: the worst per-segment RMS and peak ratio (LSTM / ANN) of each model, large test."""
    out = {}
    for lb in labels:
        rows = ev_metrics["large"]["segments"][lb]
        worst_rms = max(rows, key=lambda r: r["rms_ratio"])
        worst_peak = max(rows, key=lambda r: r["peak_ratio"])
        out[lb] = {
            "worst_rms_ratio": worst_rms["rms_ratio"],
            "worst_rms_segment": worst_rms["segment"],
            "worst_peak_ratio": worst_peak["peak_ratio"],
            "worst_peak_segment": worst_peak["segment"],
            "pass": bool(worst_rms["rms_ratio"] <= 1 + tolerance and worst_peak["peak_ratio"] <= 1 + tolerance),
        }
    return out


@dataclass
class PaperComparison:
    """ANN only against ANN + LSTM on f_test x 0.1 and x 1 (comparison.json, the main report sections).

    Attributes:
        setup: the run's settings, for the report header.
        labels: the model labels (``seed 0``...); ``median_label`` the median seed by peak e_q.
        summary: :func:`~lstmac.paper.evaluation.summarise_seeds` of :data:`KEYS`.
        metrics: the evaluation's metrics (per scale: windows, switches, oscillations, segments).
        training: seeds, best episode / score per seed, episodes, seconds, and ``per_seed`` rows
            (best and last validation score, diverged episodes).
        switch_times: the uncertainty's switch times.
        evaluation, curves: the runs and learning curves behind the figures (not in ``to_dict``).
    """

    key: ClassVar[str] = "comparison"

    setup: RunSetup
    labels: list[str]
    median_label: str
    summary: dict[str, Any]
    metrics: dict[str, Any]
    training: dict[str, Any]
    switch_times: list[float]
    evaluation: Evaluation | None = field(default=None, repr=False, compare=False)
    curves: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False, compare=False)
    zoom: tuple[float, float] = (33.0, 38.0)

    # ------------------------------------------------------------ verdicts
    @property
    def targets(self) -> list[dict[str, Any]]:
        return check_targets(self.summary)

    @property
    def segments(self) -> dict[str, Any]:
        return segment_check(self.metrics, self.labels)

    @property
    def small_test_better(self) -> bool:
        """Peak and RMS e_q of every seed below ANN only on the small test (no start-up kick)."""
        small = self.summary["small"]["0-60"]
        return all(
            small[k]["per_model"][lb] < small[k]["ann"] for k in ("peak_e_q_deg", "rms_e_q_deg") for lb in self.labels
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "summary": self.summary,
            "targets": self.targets,
            "segments_0_110": self.segments,
            "evaluation": self.metrics,
            "training": self.training,
            "median_seed": self.median_label,
            "setup": self.setup.to_dict(),
        }

    # ------------------------------------------------------------ figures
    def plot(self, fig_dir: Path) -> dict[str, str]:
        """Figs 4-9 of the median model (tracking, errors, controls; small and large, 0-60 s with a zoom
        panel), the errors over 0-110 s, and the learning curves."""
        fig_dir = Path(fig_dir)
        out: dict[str, str] = {}
        ev = self.evaluation
        if ev is not None:
            for slabel in ev.scales:
                runs = {"ANN only": ev.ann[slabel], "ANN + LSTM": ev.lstm[self.median_label][slabel]}
                kind = f"{slabel} uncertainty (f_test x {ev.scales[slabel]:g})"
                win = (0.0, 60.0)
                out[f"tracking_{slabel}"] = save_figure(
                    plot_tracking(runs, window=win, zoom=self.zoom, title=f"Tracking, {kind}"),
                    fig_dir / f"tracking_{slabel}.png",
                )
                out[f"errors_{slabel}"] = save_figure(
                    plot_errors(runs, window=win, zoom=self.zoom, title=f"Tracking errors, {kind}"),
                    fig_dir / f"errors_{slabel}.png",
                )
                out[f"controls_{slabel}"] = save_figure(
                    plot_controls(runs, window=win, zoom=self.zoom, title=f"Control inputs, {kind}"),
                    fig_dir / f"controls_{slabel}.png",
                )
                out[f"errors_{slabel}_110"] = save_figure(
                    plot_errors(runs, window=(0.0, 110.0), zoom=(60.0, 70.0), title=f"Tracking errors 0-110 s, {kind}"),
                    fig_dir / f"errors_{slabel}_110.png",
                )
        if self.curves:
            out["learning_curves"] = save_figure(
                plot_learning_curves(self.curves, title="Learning curves (validation: lower is better, 1 = ANN only)"),
                fig_dir / "learning_curves.png",
            )
        return out

    # ------------------------------------------------------------ markdown
    def tables_markdown(self) -> str:
        """The comparison tables (comparison.md): median, worst and each seed, with improvement ratios."""
        lines: list[str] = []
        for slabel, wins in self.summary.items():
            scale = self.metrics[slabel]["scale"]
            for wl, rows in wins.items():
                lines.append(f"\n#### f_test x {scale:g}, {wl} s\n")
                body = []
                for key, row in rows.items():
                    per = [fmt(row["per_model"][lb], 4) for lb in self.labels]
                    imp = pct(row["improvement_median"]) if key not in ("frac_rate_sat", "frac_mag_sat") else ""
                    body.append(
                        [
                            METRIC_NAMES.get(key, key),
                            fmt(row["ann"], 4),
                            fmt(row["median"], 4),
                            imp,
                            fmt(row["worst"], 4),
                            *per,
                        ]
                    )
                lines += markdown_table(
                    ["metric", "ANN only", "ANN + LSTM median", "improvement", "worst seed", *self.labels], body
                )
        return "\n".join(lines) + "\n"

    def to_markdown(self, figures: Mapping[str, str] | None = None) -> str:
        figures = figures or {}
        L: list[str] = ["## Headline: f_test x 1, 0-60 s (paper Fig. 8)\n"]
        rows = [
            [
                r["metric"],
                r["target"],
                pct(r["value"]) if "lower" in r["target"] else fmt(r["value"]),
                "yes" if r["pass"] else "**no**",
            ]
            for r in self.targets
        ]
        kick = self.small_test_better
        rows.append(
            [
                "small test (x 0.1): peak and RMS e_q below ANN only, every seed",
                "better",
                "yes" if kick else "no",
                "yes" if kick else "**no**",
            ]
        )
        segs = self.segments
        seg_ok = all(v["pass"] for v in segs.values())
        worst = max(max(v["worst_rms_ratio"], v["worst_peak_ratio"]) for v in segs.values())
        rows.append(
            [
                f"0-110 s, large: no segment worse than ANN only by > {100 * SEGMENT_TOLERANCE:.0f} % (RMS and "
                "peak e_q per segment, ANN values floored at the 2 % band)",
                f"<= {1 + SEGMENT_TOLERANCE:.2f}",
                f"{worst:.3f}",
                "yes" if seg_ok else "**no**",
            ]
        )
        L += markdown_table(["check", "target", "value", "pass"], rows)
        L += [
            "",
            "## Comparison tables\n",
            "Improvement = 1 - (ANN + LSTM) / (ANN only).  Same trained models for the small and the large test; "
            "the ANN starts from the same V(0) in every run.\n",
            self.tables_markdown(),
        ]
        large = self.metrics["large"]
        osc_a = large["ann_oscillations"]
        osc_l = large["lstm_oscillations"]
        shown = self.switch_times[: len(osc_a)]
        first = ", ".join(f"{t:g}" for t in shown if t < 60.0)
        L += [
            "## Oscillation after the switches\n",
            "Sign changes of e_q with |e_q| above the 2 % band within 10 s of each switch "
            f"(switches at {first} s in the paper's 0-60 s, and later ones up to 110 s).\n",
        ]
        L += markdown_table(
            ["switch t [s]", "ANN only", *self.labels],
            [[f"{ts:g}", str(osc_a[i]), *(str(osc_l[lb][i]) for lb in self.labels)] for i, ts in enumerate(shown)],
        )
        L += ["", "## Per-segment comparison over 0-110 s (large)\n"]
        L += markdown_table(
            ["model", "worst RMS ratio (segment)", "worst peak ratio (segment)"],
            [
                [
                    lb,
                    f"{v['worst_rms_ratio']:.3f} ({v['worst_rms_segment']})",
                    f"{v['worst_peak_ratio']:.3f} ({v['worst_peak_segment']})",
                ]
                for lb, v in segs.items()
            ],
        )
        L += ["", "## Training stability\n"]
        L += markdown_table(
            ["seed", "best validation score", "at episode", "last validation score", "diverged episodes"],
            [
                [
                    str(r["seed"]),
                    fmt(r["best_val_score"], 4),
                    str(r["best_episode"]),
                    fmt(r["last_val_score"], 4),
                    str(r["diverged_episodes"]),
                ]
                for r in self.training["per_seed"]
            ],
        )
        s = self.setup
        L += [
            "",
            "Validation score: mean over the validation runs (f_train x "
            f"{s.val_scales} and {s.val_random} random schedules; never f_test) and over the plant states of "
            "RMS and peak |e|, each divided by its ANN-only value.  1 = ANN only.\n",
        ]
        L += figure_block(figures, "learning_curves")
        L.append(f"## Figures (model {self.median_label}, the median seed by peak e_q)\n")
        for key, title in (
            ("tracking_small", "Fig. 4: tracking, small"),
            ("errors_small", "Fig. 5: errors, small"),
            ("controls_small", "Fig. 6: control inputs, small"),
            ("tracking_large", "Fig. 7: tracking, large"),
            ("errors_large", "Fig. 8: errors, large"),
            ("controls_large", "Fig. 9: control inputs, large"),
            ("errors_large_110", "errors over 0-110 s, large (not shown in the paper)"),
        ):
            L += figure_block(figures, key, title)
        return "\n".join(L) + "\n"


def _last_finite(values: Sequence[float]) -> float:
    vals = [v for v in values if math.isfinite(v)]
    return vals[-1] if vals else float("nan")


def paper_comparison(
    ev: Evaluation,
    *,
    setup: RunSetup,
    labels: Sequence[str],
    logs: Mapping[int, Sequence[Mapping]],
    best_episode: Sequence[int],
    best_score: Sequence[float],
    episodes: int,
    seconds: float,
) -> PaperComparison:
    """Summarise an evaluation of the trained models (see :class:`PaperComparison`).

    Arguments:
        ev: ANN only and ANN + each model on f_test x 0.1 (``small``) and x 1 (``large``).
        setup: the run's settings.
        labels: the model labels, in the order of ``setup.seeds``.
        logs: the training log rows per seed (``episode``, ``loss``, ``val_score``, ``diverged``).
        best_episode, best_score: the kept checkpoint of each seed.
    """
    summary = summarise_seeds(ev.metrics, KEYS)
    large60 = summary["large"]["0-60"]["peak_e_q_deg"]["per_model"]
    median_label = sorted(large60, key=large60.get)[len(large60) // 2]
    per_seed = [
        {
            "seed": sd,
            "best_val_score": float(bs),
            "best_episode": int(be),
            "last_val_score": _last_finite([float(r["val_score"]) for r in logs[sd]]),
            "diverged_episodes": int(sum(bool(r["diverged"]) for r in logs[sd])),
            "gradient_overflows": int(sum(bool(r.get("gradient_overflow", False)) for r in logs[sd])),
        }
        for sd, be, bs in zip(setup.seeds, best_episode, best_score)
    ]
    training = {
        "seeds": list(setup.seeds),
        "best_episode": list(best_episode),
        "best_val_score": list(best_score),
        "episodes": episodes,
        "seconds": seconds,
        "per_seed": per_seed,
    }
    curves = {
        lb: {k: np.array([r[k] for r in logs[sd]], dtype=float) for k in ("episode", "loss", "val_score")}
        for lb, sd in zip(labels, setup.seeds)
    }
    switch_times = [float(t) for t in next(iter(ev.ann.values())).uncertainty.switch_times]
    return PaperComparison(
        setup=setup,
        labels=list(labels),
        median_label=median_label,
        summary=summary,
        metrics=ev.metrics,
        training=training,
        switch_times=switch_times,
        evaluation=ev,
        curves=curves,
    )
