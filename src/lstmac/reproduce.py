"""``lstmac reproduce``: the paper's experiments end to end, written up in report.md.

Steps (each writes into the output folder):

1. normalisation constants (1000 runs of f_train x U[0, 1]);
2. training of N seeds concurrently (``train/seed-<s>/``, with checkpoints and resume);
3. f_test small (0.1) and large (1.0), ANN only against ANN + LSTM, same models for
   both, windows 0-60 s and 0-110 s (``evaluation/``);
4. figures in the style of Figs 4-9 and the learning curves;
5. ``comparison.json`` / ``comparison.md`` and ``report.md``.

6. the saturation study, the frequency roles and the stability report
   (:mod:`lstmac.studies`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from .config import Config, experiment_defaults, load_config
from .evaluation import Evaluation, evaluate_models, summarise_seeds
from .io import atomic_write, atomic_write_text, run_metadata, write_json
from .model import load_model
from .pipeline import experiment_for_training, run_training
from .plots import plot_controls, plot_errors, plot_learning_curves, plot_tracking

__all__ = ["reproduce", "quick_overrides", "TARGETS"]

# What issue 3 asks of the large test over 0-60 s (median over seeds / worst seed).
TARGETS = {
    "peak_e_q_deg": {"improvement": 0.65, "worst_max": 0.55},
    "rms_e_q_deg": {"improvement": 0.85},
    "peak_e_alpha_deg": {"improvement": 0.75, "worst_max": 0.15},
}
KEYS = ("peak_e_q_deg", "rms_e_q_deg", "peak_e_alpha_deg", "rms_e_alpha_deg", "peak_rate_u_deg",
        "total_variation_u_deg", "rms_f_tilde", "rms_residual", "rms_u_lstm_deg", "frac_rate_sat", "frac_mag_sat")


def quick_overrides() -> dict[str, Any]:
    """A small version for smoke tests and CI: few episodes and runs, same code paths."""
    return {"train": {"episodes": 4, "ramp_episodes": 2, "val_every": 2, "checkpoint_every": 2,
                      "normalisation_runs": 16, "val_random": 1, "val_scales": [0.5]}}


def _save_fig(fig: Any, path: Path) -> str:
    atomic_write(path, lambda fh: fig.savefig(fh, format="png", dpi=110), mode="wb")
    plt.close(fig)
    return path.name


def _fmt(x: Any, d: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{d}f}" if abs(x) >= 1e-3 or x == 0 else f"{x:.2e}"


def _pct(x: float) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.0f} %"


def figures(ev: Evaluation, label: str, folder: Path, *, zoom: tuple[float, float] = (33.0, 38.0),
            window: tuple[float, float] = (0.0, 60.0)) -> dict[str, str]:
    """Figs 4-9 for one model: tracking, errors and controls, small and large, with zoomed panels."""
    folder.mkdir(parents=True, exist_ok=True)
    out = {}
    for slabel in ev.scales:
        runs = {"ANN only": ev.ann[slabel], "ANN + LSTM": ev.lstm[label][slabel]}
        kind = f"{slabel} uncertainty (f_test x {ev.scales[slabel]:g})"
        out[f"tracking_{slabel}"] = _save_fig(plot_tracking(runs, window=window, zoom=zoom, title=f"Tracking, {kind}"),
                                              folder / f"tracking_{slabel}.png")
        out[f"errors_{slabel}"] = _save_fig(plot_errors(runs, window=window, zoom=zoom, title=f"Tracking errors, {kind}"),
                                            folder / f"errors_{slabel}.png")
        out[f"controls_{slabel}"] = _save_fig(plot_controls(runs, window=window, zoom=zoom, title=f"Control inputs, {kind}"),
                                              folder / f"controls_{slabel}.png")
        out[f"errors_{slabel}_110"] = _save_fig(
            plot_errors(runs, window=(0.0, 110.0), zoom=(60.0, 70.0), title=f"Tracking errors 0-110 s, {kind}"),
            folder / f"errors_{slabel}_110.png")
    return out


def comparison_markdown(summary: dict[str, Any], ev_metrics: dict[str, Any], labels: Sequence[str]) -> str:
    """Tables: ANN only vs ANN + LSTM (median, worst, each seed) with improvement ratios."""
    lines = []
    names = {"peak_e_q_deg": "peak abs(e_q) [deg/s]", "rms_e_q_deg": "RMS e_q [deg/s]",
             "peak_e_alpha_deg": "peak abs(e_alpha) [deg]", "rms_e_alpha_deg": "RMS e_alpha [deg]",
             "peak_rate_u_deg": "peak abs(du/dt) applied [deg/s]", "total_variation_u_deg": "total variation of u [deg]",
             "rms_f_tilde": "RMS f - f_hat [rad]", "rms_residual": "RMS uncancelled f + u_ad + u_lstm [rad]",
             "rms_u_lstm_deg": "RMS u_lstm [deg]", "frac_rate_sat": "time in rate saturation",
             "frac_mag_sat": "time in magnitude saturation"}
    for slabel, wins in summary.items():
        scale = ev_metrics[slabel]["scale"]
        for wl, rows in wins.items():
            lines.append(f"\n#### f_test x {scale:g}, {wl} s\n")
            lines.append("| metric | ANN only | ANN + LSTM median | improvement | worst seed | "
                         + " | ".join(labels) + " |")
            lines.append("| --- | --- | --- | --- | --- | " + " | ".join("---" for _ in labels) + " |")
            for key, row in rows.items():
                per = " | ".join(_fmt(row["per_model"][lb], 4) for lb in labels)
                imp = _pct(row["improvement_median"]) if key not in ("frac_rate_sat", "frac_mag_sat") else ""
                lines.append(f"| {names.get(key, key)} | {_fmt(row['ann'], 4)} | {_fmt(row['median'], 4)} | {imp} | "
                             f"{_fmt(row['worst'], 4)} | {per} |")
    return "\n".join(lines) + "\n"


def check_targets(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue-3 targets on the large test over 0-60 s, with pass/fail."""
    rows = summary["large"]["0-60"]
    out = []
    for key, tgt in TARGETS.items():
        row = rows[key]
        out.append({"metric": key, "target": f">= {100 * tgt['improvement']:.0f} % lower (median)",
                    "value": row["improvement_median"], "pass": row["improvement_median"] >= tgt["improvement"]})
        if "worst_max" in tgt:
            out.append({"metric": key, "target": f"worst seed <= {tgt['worst_max']}", "value": row["worst"],
                        "pass": row["worst"] <= tgt["worst_max"]})
    return out


def segment_check(ev_metrics: dict[str, Any], labels: Sequence[str], *, tolerance: float = 0.10) -> dict[str, Any]:
    """Over 0-110 s: the worst per-segment RMS and peak ratio (LSTM / ANN) of each model, large test."""
    out = {}
    for lb in labels:
        rows = ev_metrics["large"]["segments"][lb]
        worst_rms = max(rows, key=lambda r: r["rms_ratio"])
        worst_peak = max(rows, key=lambda r: r["peak_ratio"])
        out[lb] = {"worst_rms_ratio": worst_rms["rms_ratio"], "worst_rms_segment": worst_rms["segment"],
                   "worst_peak_ratio": worst_peak["peak_ratio"], "worst_peak_segment": worst_peak["segment"],
                   "pass": worst_rms["rms_ratio"] <= 1 + tolerance and worst_peak["peak_ratio"] <= 1 + tolerance}
    return out


def reproduce(out: str | Path, *, quick: bool = False, seeds: int | None = None, resume: bool = False,
              progress: bool = True, config: str | Path | None = None, saturation: bool = True) -> Path:
    """Run the paper's experiments and write ``out/report.md`` (see the module docstring)."""
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    over = quick_overrides() if quick else {}
    cfg: Config = load_config(config, over, base=experiment_defaults("reproduce"))
    n_seeds = seeds if seeds is not None else (2 if quick else 3)
    seed_list = [cfg.seed + i for i in range(n_seeds)]
    timings: dict[str, float] = {}

    t = time.perf_counter()
    run = run_training(cfg, out / "train", seeds=seed_list, resume=resume, progress=progress, seed_folders=True)
    timings["normalisation_and_training_s"] = time.perf_counter() - t
    exp = experiment_for_training(cfg)
    labels = [f"seed {sd}" for sd in seed_list]
    models = {lb: load_model(d, design=exp.design, dt=cfg.simulation.dt).component for lb, d in zip(labels, run.model_dirs)}

    t = time.perf_counter()
    ev = evaluate_models(exp.design, exp.components[0], models, dt=cfg.simulation.dt, seed=cfg.seed)
    timings["evaluation_s"] = time.perf_counter() - t
    summary = summarise_seeds(ev.metrics, KEYS)
    targets = check_targets(summary)
    segs = segment_check(ev.metrics, labels)
    large60 = summary["large"]["0-60"]["peak_e_q_deg"]["per_model"]
    median_label = sorted(large60, key=large60.get)[len(large60) // 2]

    t = time.perf_counter()
    fig_dir = out / "figures"
    figs = figures(ev, median_label, fig_dir)
    curves = {lb: {k: np.array([r[k] for r in run.logs[sd]], dtype=float) for k in ("episode", "loss", "val_score")}
              for lb, sd in zip(labels, seed_list)}
    figs["learning_curves"] = _save_fig(plot_learning_curves(curves, title="Learning curves (validation: lower is better, 1 = ANN only)"),
                                        fig_dir / "learning_curves.png")
    timings["figures_s"] = time.perf_counter() - t

    comparison = {"summary": summary, "targets": targets, "segments_0_110": segs, "evaluation": ev.metrics,
                  "training": {"seeds": seed_list, "best_episode": run.best_episode, "best_val_score": run.best_score,
                               "episodes": cfg.train.episodes, "seconds": run.seconds},
                  "median_seed": median_label}
    write_json(out / "comparison.json", comparison)
    table = comparison_markdown(summary, ev.metrics, labels)
    atomic_write_text(out / "comparison.md", table)

    from .studies import run_studies  # noqa: PLC0415  (imports reproduce's helpers)

    t = time.perf_counter()
    extra_sections, studies_json = run_studies(cfg, out, ev=ev, models=models, labels=labels, seed_list=seed_list,
                                               normalisation=run.normalisation, quick=quick, resume=resume,
                                               progress=progress, saturation=saturation, median_label=median_label)
    timings["studies_s"] = time.perf_counter() - t
    timings["total_s"] = time.perf_counter() - t0
    write_json(out / "run.json", run_metadata(cfg.seed, seeds=seed_list, quick=quick, timings=timings))
    report = _report(cfg, run, ev, summary, targets, segs, table, figs, labels, median_label, timings, quick,
                     extra_sections)
    atomic_write_text(out / "report.md", report)
    if studies_json:
        write_json(out / "studies.json", studies_json)
    return out / "report.md"


def _report(cfg: Config, run: Any, ev: Evaluation, summary: dict, targets: list, segs: dict, table: str,
            figs: dict[str, str], labels: Sequence[str], median_label: str, timings: dict, quick: bool,
            extra_sections: Sequence[str]) -> str:
    tr = cfg.train
    nrm = run.normalisation
    L: list[str] = []
    L.append("# lstmac reproduction of Inanc et al., *Neural Network Adaptive Control with LSTM*\n")
    if quick:
        L.append("> **Quick mode**: a smoke test with a handful of episodes. The numbers below say nothing "
                 "about the method; run `lstmac reproduce --out DIR` for the real reproduction.\n")
    L.append(f"Plant b747 (SPEC section 2), ANN n_h = {cfg.controller.ann.n_hidden}, F = G = {cfg.controller.ann.F}, "
             f"LSTM {tr.hidden_size} hidden units, T = dt = {cfg.simulation.dt} s.  Training: method **{tr.method}**, "
             f"{tr.episodes} episodes, k_lstm ramp over {tr.ramp_episodes}, scales {tr.scales}, "
             f"seeds {run.seeds}; {run.seconds:.0f} s for normalisation and training of all seeds "
             f"(total run {timings['total_s']:.0f} s).\n")
    L.append(f"Normalisation ({nrm.runs} runs of f_train x U[0, 1]): e_min = {np.round(nrm.e_min, 5).tolist()}, "
             f"e_max = {np.round(nrm.e_max, 5).tolist()} (alpha rad, q rad/s, xi rad).\n")
    L.append("## Headline: f_test x 1, 0-60 s (paper Fig. 8)\n")
    L.append("| check | target | value | pass |")
    L.append("| --- | --- | --- | --- |")
    for row in targets:
        val = _pct(row["value"]) if "lower" in row["target"] else _fmt(row["value"])
        L.append(f"| {row['metric']} | {row['target']} | {val} | {'yes' if row['pass'] else '**no**'} |")
    small = summary["small"]["0-60"]
    kick = all(small[k]["per_model"][lb] < small[k]["ann"] for k in ("peak_e_q_deg", "rms_e_q_deg") for lb in labels)
    L.append(f"| small test (x 0.1): peak and RMS e_q below ANN only, every seed | better | "
             f"{'yes' if kick else 'no'} | {'yes' if kick else '**no**'} |")
    seg_ok = all(v["pass"] for v in segs.values())
    worst = max(max(v["worst_rms_ratio"], v["worst_peak_ratio"]) for v in segs.values())
    L.append(f"| 0-110 s, large: no segment worse than ANN only by > 10 % (RMS and peak e_q per segment, "
             f"ANN values floored at the 2 % band) | <= 1.10 | "
             f"{worst:.3f} | {'yes' if seg_ok else '**no**'} |")
    L.append("")
    L.append("## Comparison tables\n")
    L.append("Improvement = 1 - (ANN + LSTM) / (ANN only).  Same trained models for the small and the large test; "
             "the ANN starts from the same V(0) in every run.\n")
    L.append(table)
    L.append("## Oscillation after the switches\n")
    L.append("Sign changes of e_q with |e_q| above the 2 % band within 10 s of each switch "
             "(paper switches at 2, 8, 12, 20, 28, 34, 40, 49, 53 s).\n")
    L.append("| switch t [s] | " + " | ".join(["ANN only", *labels]) + " |")
    L.append("| --- | " + " | ".join("---" for _ in range(len(labels) + 1)) + " |")
    osc_a = ev.metrics["large"]["ann_oscillations"]
    osc_l = ev.metrics["large"]["lstm_oscillations"]
    times = next(iter(ev.ann.values())).uncertainty.switch_times
    for i, ts in enumerate(times[: len(osc_a)]):
        L.append(f"| {ts:g} | {osc_a[i]} | " + " | ".join(str(osc_l[lb][i]) for lb in labels) + " |")
    L.append("")
    L.append("## Per-segment comparison over 0-110 s (large)\n")
    L.append("| model | worst RMS ratio (segment) | worst peak ratio (segment) |")
    L.append("| --- | --- | --- |")
    for lb, v in segs.items():
        L.append(f"| {lb} | {v['worst_rms_ratio']:.3f} ({v['worst_rms_segment']}) | "
                 f"{v['worst_peak_ratio']:.3f} ({v['worst_peak_segment']}) |")
    L.append("")
    L.append("## Training stability\n")
    L.append("| seed | best validation score | at episode | last validation score | diverged episodes |")
    L.append("| --- | --- | --- | --- | --- |")
    for sd, be, bs in zip(run.seeds, run.best_episode, run.best_score):
        rows = run.logs[sd]
        vals = [r["val_score"] for r in rows if math.isfinite(r["val_score"])]
        L.append(f"| {sd} | {bs:.4f} | {be} | {vals[-1] if vals else float('nan'):.4f} | "
                 f"{sum(r['diverged'] for r in rows)} |")
    L.append("\nValidation score: mean over the validation runs (f_train x "
             f"{tr.val_scales} and {tr.val_random} random schedules; never f_test) and over the plant states of "
             "RMS and peak |e|, each divided by its ANN-only value.  1 = ANN only.\n")
    L.append(f"![learning curves](figures/{figs['learning_curves']})\n")
    L.append(f"## Figures (model {median_label}, the median seed by peak e_q)\n")
    for key, title in (("tracking_small", "Fig. 4: tracking, small"), ("errors_small", "Fig. 5: errors, small"),
                       ("controls_small", "Fig. 6: control inputs, small"), ("tracking_large", "Fig. 7: tracking, large"),
                       ("errors_large", "Fig. 8: errors, large"), ("controls_large", "Fig. 9: control inputs, large"),
                       ("errors_large_110", "errors over 0-110 s, large (not shown in the paper)")):
        L.append(f"### {title}\n\n![{key}](figures/{figs[key]})\n")
    L.extend(extra_sections)
    return "\n".join(L) + "\n"
