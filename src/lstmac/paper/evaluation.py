"""Evaluation of trained LSTMs on f_test (paper Section IV, docs/method.md section 3).

For each scale (small 0.1, large 1.0) the closed loop runs 110 s with the ANN only
and with the ANN + each trained LSTM, from the same ANN initial weights; on request
also with the perfect-knowledge canceller (:class:`~lstmac.controllers.Oracle`, the
reference that docs/method.md section 3 reads every controller against) through the same
actuator.  The metrics of docs/method.md section 4 are taken over 0-60 s (the paper's figures)
and 0-110 s, plus per-segment comparisons, an oscillation count after each switch and
the applied control's peak rate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lstmac.bounds.oracle import Oracle
from lstmac.controllers import AdaptiveNN, Compensator
from lstmac.core.actuator import Actuator
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.metrics import tracking_error, window_label
from lstmac.core.result import SimulationResult
from lstmac.core.simulator import Simulator
from lstmac.core.uncertainty import Uncertainty, get_uncertainty

__all__ = [
    "evaluate_models",
    "Evaluation",
    "oscillation_count",
    "segment_table",
    "headline",
    "summarise_seeds",
    "EVAL_SCALES",
    "EVAL_WINDOWS",
]

EVAL_SCALES = {"small": 0.1, "large": 1.0}
EVAL_WINDOWS = ((0.0, 60.0), (0.0, 110.0))


@dataclass
class Evaluation:
    """Results per scale label: ``ann`` (ANN only), ``lstm[label]`` for each model and, when
    asked for, ``oracle`` (the perfect-knowledge canceller)."""

    scales: dict[str, float]
    ann: dict[str, SimulationResult]
    lstm: dict[str, dict[str, SimulationResult]]
    metrics: dict[str, Any] = field(default_factory=dict)
    oracle: dict[str, SimulationResult] = field(default_factory=dict)


def oscillation_count(
    res: SimulationResult, *, output: int = 0, band: float | None = None, horizon: float = 10.0
) -> list[int]:
    """Sign changes of the output error with |e| above the band, within ``horizon`` s after each switch.

    A well-damped return to zero gives 0 or 1; the ANN's lightly damped ringing gives many.
    """
    plant = res.design.plant
    C = np.vstack([plant.C_p, np.zeros((plant.s, plant.s))])
    y = tracking_error(res.signals) @ C[:, output]
    band = 0.02 * float(res.reference.band_amplitude()[output]) if band is None else band
    t = res.t
    counts = []
    for ts in res.uncertainty.switch_times:
        if ts > t[-1]:
            continue
        sel = (t >= ts) & (t < ts + horizon)
        seg = y[sel]
        big = np.abs(seg) > band
        signs = np.sign(seg[big])
        counts.append(int(np.sum(signs[1:] != signs[:-1])) if signs.size > 1 else 0)
    return counts


def segment_table(
    ann: SimulationResult, lstm: SimulationResult, *, output: int = 0, floor: float | None = None
) -> list[dict[str, Any]]:
    """Per uncertainty segment: RMS and peak of the output error, ANN only vs ANN + LSTM, and the ratios.

    A ratio divides by ``max(ANN-only value, floor)``; the floor (default the 2 % settling
    band) keeps segments where both errors are at rounding level (f = 0) from producing
    meaningless ratios.
    """
    plant = ann.design.plant
    floor = 0.02 * float(ann.reference.band_amplitude()[output]) if floor is None else floor
    C = np.vstack([plant.C_p, np.zeros((plant.s, plant.s))])
    ya = tracking_error(ann.signals) @ C[:, output]
    yl = tracking_error(lstm.signals) @ C[:, output]
    t = ann.t
    rows = []
    unc = ann.uncertainty
    for i, seg in enumerate(unc.segments):
        end = min(seg.end, float(t[-1]) + 1e-9)
        sel = (t >= seg.start - 1e-9) & (t < end - 1e-9)
        if not sel.any():
            continue
        ra, rl = float(np.sqrt(np.mean(ya[sel] ** 2))), float(np.sqrt(np.mean(yl[sel] ** 2)))
        pa, pl = float(np.max(np.abs(ya[sel]))), float(np.max(np.abs(yl[sel])))
        rows.append(
            {
                "segment": i,
                "start": seg.start,
                "end": seg.end,
                "expr": seg.label,
                "rms_ann": ra,
                "rms_lstm": rl,
                "rms_ratio": rl / max(ra, floor),
                "peak_ann": pa,
                "peak_lstm": pl,
                "peak_ratio": pl / max(pa, floor),
            }
        )
    return rows


def headline(met: Mapping[str, Any], plant_state_names: Sequence[str], output_names: Sequence[str]) -> dict[str, float]:
    """The numbers of the paper's figures from one metrics window (degrees)."""
    out: dict[str, float] = {}
    for name in plant_state_names:
        for kind in ("peak", "rms"):
            key = f"{kind}_e_{name}_deg"
            out[key] = met.get(key, met.get(f"{kind}_e_{name}", float("nan")))
    out["peak_rate_u_deg"] = met.get("peak_rate_u_deg", met.get("peak_rate_u"))
    out["total_variation_u_deg"] = met.get("total_variation_u_deg", met.get("total_variation_u"))
    out["frac_rate_sat"] = met["frac_rate_sat"]
    out["frac_mag_sat"] = met["frac_mag_sat"]
    out["rms_u_lstm_deg"] = met.get("rms_u_lstm_deg", met.get("rms_u_lstm"))
    out["rms_f_tilde"] = met["rms_f_tilde"]
    out["rms_residual"] = met["rms_residual"]
    for oname in output_names:
        key = f"mean_settling_time_e_{oname}"
        if key in met:
            out[key] = met[key]
    return out


def evaluate_models(
    design: ClosedLoopDesign,
    ann: AdaptiveNN,
    models: Mapping[str, Compensator],
    *,
    actuator: Actuator | None = None,
    scales: Mapping[str, float] = EVAL_SCALES,
    duration: float = 110.0,
    seed: int = 0,
    dt: float = 0.01,
    test: Uncertainty | None = None,
    oracle: bool = False,
) -> Evaluation:
    """Run ANN only and ANN + each model on f_test at each scale; compute the metrics.

    Arguments:
        models: label -> compensator (k_lstm = 1).
        actuator: actuator in the loop (the saturation study passes the elevator limits).
        seed: the ANN's initial weights, shared by all runs.
        test: the test schedule (default ``paper-test``).
        oracle: also run the perfect-knowledge canceller ``u = -K x - f(x, t)`` through the
            same actuator, same schedule and seed (``Evaluation.oracle``, and ``"oracle"`` in
            each metrics window).
    """
    plant = design.plant
    test = test or get_uncertainty("paper-test", plant.state_names, m=plant.m)
    ann_sim = Simulator(design, [ann], actuator=actuator, dt=dt)
    ev = Evaluation(dict(scales), {}, {label: {} for label in models})
    for slabel, scale in scales.items():
        unc = test.with_scale(scale)
        ev.ann[slabel] = ann_sim.run(unc, duration=duration, seed=seed)
        ev.ann[slabel].label = "ANN only"
        if oracle:
            ev.oracle[slabel] = Simulator(design, [Oracle()], actuator=actuator, dt=dt).run(
                unc, duration=duration, seed=seed
            )
            ev.oracle[slabel].label = "oracle (perfect knowledge)"
        for label, comp in models.items():
            sim = Simulator(design, [ann, comp], actuator=actuator, dt=dt)
            res = sim.run(unc, duration=duration, seed=seed)
            res.label = f"ANN + LSTM ({label})"
            ev.lstm[label][slabel] = res
    ev.metrics = _metrics(ev)
    return ev


def _metrics(ev: Evaluation) -> dict[str, Any]:
    first = next(iter(ev.ann.values()))
    plant = first.design.plant
    out: dict[str, Any] = {}
    for slabel in ev.scales:
        entry: dict[str, Any] = {"scale": ev.scales[slabel], "windows": {}}
        ann_m = ev.ann[slabel].metrics(EVAL_WINDOWS)
        entry["ann_oscillations"] = oscillation_count(ev.ann[slabel])
        per_model = {label: ev.lstm[label][slabel].metrics(EVAL_WINDOWS) for label in ev.lstm}
        oracle_m = ev.oracle[slabel].metrics(EVAL_WINDOWS) if slabel in ev.oracle else None
        for w in EVAL_WINDOWS:
            wl = window_label(w)
            win = {"ann": headline(ann_m["windows"][wl], plant.state_names, plant.output_names), "lstm": {}}
            win["ann_switches"] = ann_m["windows"][wl]["switches"]
            if oracle_m is not None:
                win["oracle"] = headline(oracle_m["windows"][wl], plant.state_names, plant.output_names)
                win["oracle"]["switches"] = oracle_m["windows"][wl]["switches"]
                win["oracle"]["settling_band"] = oracle_m["windows"][wl]["settling_band"]
            for label, m in per_model.items():
                win["lstm"][label] = headline(m["windows"][wl], plant.state_names, plant.output_names)
                win["lstm"][label]["switches"] = m["windows"][wl]["switches"]
            entry["windows"][wl] = win
        entry["lstm_oscillations"] = {label: oscillation_count(ev.lstm[label][slabel]) for label in ev.lstm}
        entry["segments"] = {label: segment_table(ev.ann[slabel], ev.lstm[label][slabel]) for label in ev.lstm}
        entry["energy_share"] = {
            "ann": ann_m["windows"][window_label(EVAL_WINDOWS[-1])]["energy_share"],
            "lstm": {
                label: m["windows"][window_label(EVAL_WINDOWS[-1])]["energy_share"] for label, m in per_model.items()
            },
        }
        out[slabel] = entry
    return out


def summarise_seeds(metrics: Mapping[str, Any], keys: Sequence[str]) -> dict[str, Any]:
    """Median and worst (max) over models of each key, with the improvement over ANN only.

    Returns ``{scale: {window: {key: {ann, median, worst, per_model, improvement_median}}}}``
    where ``improvement = 1 - lstm / ann`` (0.65 means 65 % lower).  A key the ANN-only run
    does not have (``rms_u_lstm_deg``: it has no compensator) keeps its row with ``ann``
    None and no improvement; a key some model lacks is left out.
    """
    out: dict[str, Any] = {}
    for slabel, entry in metrics.items():
        out[slabel] = {}
        for wl, win in entry["windows"].items():
            rows = {}
            for key in keys:
                a = win["ann"].get(key)
                vals = [win["lstm"][lb].get(key) for lb in win["lstm"]]
                if not vals or any(v is None for v in vals):
                    continue
                vals_f = np.array(vals, dtype=float)
                med = float(np.median(vals_f))
                rows[key] = {
                    "ann": a,
                    "median": med,
                    "worst": float(np.max(vals_f)),
                    "per_model": dict(zip(win["lstm"], map(float, vals_f))),
                    "improvement_median": 1.0 - med / a if a else float("nan"),
                    "improvement_worst": 1.0 - float(np.max(vals_f)) / a if a else float("nan"),
                }
            out[slabel][wl] = rows
    return out
