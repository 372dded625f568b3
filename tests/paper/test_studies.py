"""The study results: prose derived from their own numbers (both signs), JSON content, the oracle,
and the one ANN factory (bug 4).  Hand-made numbers, no training."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lstmac.experiments.common import attribution_sentence, change_phrase, ratio, ratio_phrase
from lstmac.paper import FrequencyRoles, LyapunovTrace, SaturationStudy
from lstmac.paper.saturation import GROUPS, METRICS, ORACLE

SWITCHES = [2.0, 8.0, 28.0, 34.0]


# ------------------------------------------------------------------ phrases
def test_change_phrase_follows_the_sign():
    assert change_phrase(79.0, 70.0, "the total variation", unit="deg", d=1).startswith(
        "lowers the total variation by 11 %"
    )
    assert change_phrase(70.0, 79.0, "the total variation", d=1).startswith("raises the total variation by 13 %")
    assert change_phrase(0.590, 0.5903, "the peak").startswith("leaves the peak unchanged")
    assert "n/a" in change_phrase(float("nan"), 1.0, "x")


def test_ratio_phrase_and_ratio():
    assert ratio_phrase(1.18, "the oracle's") == "18 % above the oracle's"
    assert ratio_phrase(0.90, "the oracle's") == "10 % below the oracle's"
    assert ratio_phrase(1.01, "the oracle's") == "within 2 % of the oracle's"
    assert ratio(0.59, 0.5) == pytest.approx(1.18)
    assert ratio(0.2, 0.001, floor=0.1) is None and ratio(1.0, 0.0) is None and ratio(None, 1.0) is None


@pytest.mark.parametrize(
    ("none", "blind", "informed", "expect", "reject"),
    [
        (807.0, 79.0, 70.0, "99 % is already there with u_r zeroed", "gives back"),  # the flag helps a little
        (800.0, 440.0, 80.0, "50 % is already there with u_r zeroed", "gives back"),  # half and half
        (807.0, 70.0, 79.0, "gives back 1 % of it", "is the flag's"),  # the flag hurts
        (807.0, 900.0, 79.0, "the flag accounts for all of it", "already there"),  # zeroed is worse than none
        (80.0, 80.0, 90.0, "increase in total variation", "reduction"),  # informed is worse than none
        (80.0, 80.0, 80.2, "no change to attribute", "%"),  # nothing to split
    ],
)
def test_attribution_sentence_follows_the_signs(none, blind, informed, expect, reject):
    text = attribution_sentence(none, blind, informed, "total variation")
    assert expect in text
    assert reject not in text


# ------------------------------------------------------------------ saturation
def _row(peak, **kw):
    base = {
        "peak_e_q_deg": peak,
        "rms_e_q_deg": peak / 6,
        "peak_e_alpha_deg": 0.18,
        "total_variation_u_deg": 70.0,
        "frac_rate_sat": 0.012,
        "frac_mag_sat": 0.0,
        "peak_rate_u_deg": 37.0,
    }
    base.update(kw)
    return base


def saturation_result(
    *, informed_tv=70.0, blind_tv=79.0, oracle_peak=0.501, informed_peak=0.590, informed_rate=0.012, blind_rate=0.019
) -> SaturationStudy:
    table = {
        "ANN only": _row(1.179, total_variation_u_deg=181.0, frac_rate_sat=0.0),
        "no saturation info": _row(28.7, total_variation_u_deg=807.0, frac_rate_sat=0.93),
        "rate-informed": _row(informed_peak, total_variation_u_deg=informed_tv, frac_rate_sat=informed_rate),
        "rate-informed, u_r zeroed": _row(0.590, total_variation_u_deg=blind_tv, frac_rate_sat=blind_rate),
        ORACLE: _row(oracle_peak, total_variation_u_deg=55.0, frac_rate_sat=0.017, peak_e_alpha_deg=0.171),
    }
    for g in ("no saturation info", "rate-informed", "rate-informed, u_r zeroed"):
        table[g]["per_seed"] = {
            f"{g} seed {i}": _row(table[g]["peak_e_q_deg"] * f) for i, f in enumerate((0.98, 1.0, 1.03))
        }
    peaks = {
        "ANN only": [1.1, 1.0, 0.11, 1.179],
        "no saturation info": [21.0, 21.0, 22.0, 27.0],
        "rate-informed": [0.51, 0.58, 0.036, informed_peak],
        "rate-informed, u_r zeroed": [0.50, 0.58, 0.036, 0.59],
        ORACLE: [0.41, 0.49, 0.001, oracle_peak],
    }
    return SaturationStudy(
        table=table,
        switch_times=SWITCHES,
        switch_peaks=peaks,
        ratio_floor=0.115,
        u_r_weight_norm={"seed 0": 0.42},
        oscillations={"ANN only": [3, 2]},
        training={"episodes": 120, "scales": [0.05, 0.12], "best_episode": [105], "seeds": [0]},
        limits={"u_min": -23.0, "u_max": 17.0, "rate_max": 37.0},
    )


def test_saturation_flag_helps_prose():
    res = saturation_result(informed_tv=70.0, blind_tv=79.0)
    md = res.to_markdown({})
    assert "lowers the total variation of u by 11 % (79.0 -> 70.0 deg)" in md
    assert "99 % is already there with u_r zeroed" in md and "the other 1 % is the flag's" in md
    assert "lowers the time in rate saturation" in md
    assert "gives back" not in md


def test_saturation_flag_hurts_prose():
    res = saturation_result(informed_tv=79.0, blind_tv=70.0, informed_rate=0.019, blind_rate=0.012)
    md = res.to_markdown({})
    assert "raises the total variation of u by 13 % (70.0 -> 79.0 deg)" in md
    assert "raises the time in rate saturation" in md
    assert "gives back 1 % of it" in md
    assert "the flag's" not in md and "already there with u_r zeroed" not in md


def test_saturation_oracle_row_and_ratios():
    res = saturation_result(oracle_peak=0.501, informed_peak=0.590)
    md = res.to_markdown({})
    assert "| oracle (perfect knowledge) |" in md and "| peak abs(e_q) / oracle's |" in md
    assert "floor" not in md.replace("not a proven floor", "") and "within a few per cent" not in md
    assert res.peak_ratio("rate-informed") == pytest.approx(0.590 / 0.501)
    assert "rate-informed LSTM 1.18 (18 % above it)" in md
    # per switch: n/a where the oracle's peak (0.001) is inside the band, the ratio elsewhere
    ratios = res.switch_ratios["rate-informed"]
    assert ratios[2] is None and ratios[3] == pytest.approx(0.590 / 0.501)
    assert "| rate-informed LSTM | 1.24 | 1.18 | n/a | 1.18 |" in md
    assert "even perfect cancellation of f through these limits does not reach that level" in md
    assert "**no** (0.590 deg/s" in md
    data = json.loads(json.dumps(res.to_dict()))
    assert ORACLE in data["table"] and ORACLE in data["switch_peaks"]
    assert data["peak_e_q_ratio_to_oracle"]["rate-informed"]["median"] == pytest.approx(0.590 / 0.501)
    assert data["switch_ratios_to_oracle"]["ANN only"][2] is None
    assert "rate-limit floor" not in json.dumps(data)
    assert data["target_fig12"] is False and data["oracle_reaches_fig12"] is False


def test_saturation_below_the_oracle_and_at_the_paper_level():
    res = saturation_result(oracle_peak=0.48, informed_peak=0.45)
    md = res.to_markdown({})
    assert "perfect cancellation through these limits reaches it" in md
    assert "peak abs(e_q) 6 % below the oracle's" in md
    assert "**yes** (0.450 deg/s" in md
    assert res.to_dict()["target_fig12"] is True


def test_saturation_groups_and_metrics_are_complete():
    res = saturation_result()
    assert set(res.table) == set(GROUPS)
    assert all(set(METRICS) <= set(res.table[g]) for g in GROUPS)
    assert res.plot(__import__("pathlib").Path("/nonexistent")) == {}  # no runs: nothing to draw


# ------------------------------------------------------------------ frequency roles
def _frequency(hi_lstm, hi_ad, hi_alone):
    def s(high):
        return {"cutoff": {"low": 1 - high, "high": high}, "fastest": {"low": 1 - high / 3, "high": high / 3}}

    return FrequencyRoles(
        cutoff_hz=0.067,
        fastest_hz=0.215,
        labels=["seed 0"],
        median_label="seed 0",
        shares={"ANN only: u_ad": s(hi_alone), "seed 0: u_ad": s(hi_ad), "seed 0: u_lstm": s(hi_lstm)},
    )


def test_frequency_verdict_follows_the_numbers():
    yes = _frequency(0.27, 0.027, 0.37)
    assert yes.supports_claim and "**support**" in yes.to_markdown({}) and "falls from 0.370" in yes.to_markdown({})
    assert "takes over the fast transients" in yes.to_markdown({})
    rises = _frequency(0.27, 0.05, 0.03)
    assert (
        rises.supports_claim
        and "rises with the LSTM" in rises.to_markdown({})
        and "falls from" not in rises.to_markdown({})
    )
    same = _frequency(0.9, 0.367, 0.368)
    assert "stays about the same" in same.to_markdown({}) and "takes over" not in same.to_markdown({})
    no = _frequency(0.03, 0.027, 0.37)
    assert not no.supports_claim and "**do not support**" in no.to_markdown({})
    assert no.to_dict()["supports_claim"] is False


# ------------------------------------------------------------------ stability prose
def test_lyapunov_sentence_counts_segments():
    def trace(dec, n):
        z = np.zeros(2)
        return LyapunovTrace(
            t=z, V=z, e_term=z, W_term=z, V_term=z, fits=[], segments_decreasing=dec, segments=n, e_max=0.02
        )

    assert "decreases in every segment" in trace(9, 9).sentence()
    assert "decreases in 4 of the 9 segments" in trace(4, 9).sentence()
    assert "does not decrease in any segment" in trace(0, 9).sentence()


_ANALYSES: dict[str, object] = {}  # the design's analyses, made once: the prose is what these tests read


def _stability(b747_design, runs):
    from lstmac.paper import StabilityStudy, theorem_configuration
    from lstmac.paper.stability import B747_CONSTANTS, analyse

    if not _ANALYSES:
        _ANALYSES["paper"] = analyse(b747_design, kappa=0.0, k_z=0.0, constants=B747_CONSTANTS)
        _ANALYSES["ok"] = theorem_configuration(b747_design, "sigmoid", 4, None, B747_CONSTANTS)
    paper, ok = _ANALYSES["paper"], _ANALYSES["ok"]
    inside = ok["report"]
    z = np.zeros(2)
    trace = LyapunovTrace(
        t=z, V=z, e_term=z, W_term=z, V_term=z, fits=[], segments_decreasing=1, segments=1, e_max=0.02
    )
    return StabilityStudy(
        constants=B747_CONSTANTS,
        median_label="seed 0",
        u_bar=None,
        paper=paper,
        paper_kappa=0.0,
        paper_k_z=0.0,
        theorem=inside,
        theorem_kappa=1.0,
        theorem_k_z=ok["k_z"],
        theorem_b_x=ok["constants"].b_x,
        n_hidden=4,
        lyapunov=trace,
        theorem_runs=runs,
    )


def test_stability_prose_reports_divergence_and_the_finite_run(b747_design):
    nan = float("nan")
    bad = {"dt": 0.01, "diverged_at": 1.27, "e_max": nan, "peak_e_q_deg": nan, "rms_e_q_deg": nan, "rms_v_deg": nan}
    good = {
        "dt": 0.002,
        "diverged_at": None,
        "e_max": 3e-4,
        "peak_e_q_deg": 0.015,
        "rms_e_q_deg": 0.003,
        "rms_v_deg": 3.4,
    }
    both = _stability(b747_design, {"ANN only, dt = 0.01 s": bad, "ANN only, dt = 0.002 s": good}).to_markdown({})
    assert "diverges numerically (ANN only, dt = 0.01 s at t = 1.27 s)" in both
    assert "the integration step's, not the theorem's" in both and "0.0003 (ANN only, dt = 0.002 s)" in both
    only_bad = _stability(b747_design, {"ANN only, dt = 0.01 s": bad}).to_markdown({})
    assert "no run of it stayed finite" in only_bad and "not the theorem's" not in only_bad
    fine = _stability(b747_design, {"ANN only, dt = 0.002 s": good}).to_markdown({})
    assert "diverges" not in fine


# ------------------------------------------------------------------ simulations (short)
def test_lyapunov_run_uses_the_ann_factory_with_the_V0_range():
    """Bug 4: the study rebuilt the ANN by hand and dropped V0_range."""
    from lstmac.config import experiment_defaults, load_config
    from lstmac.paper import lyapunov_run

    cfg = load_config(
        None, {"controller": {"ann": {"V0_low": 2.0, "V0_high": 2.5}}}, base=experiment_defaults("reproduce")
    )
    res = lyapunov_run(cfg, duration=0.05)
    V0 = np.asarray(res["ann_V"][0])
    assert np.all((V0 >= 2.0) & (V0 <= 2.5))


@pytest.mark.slow
def test_oracle_is_below_the_old_rate_limit_floor():
    """Bug 3: the perfect-knowledge canceller through the b747 elevator limits peaks below the first-order
    'floor' |b_q| Delta f^2 / (2 R) = 0.597 deg/s that the study used to print for the 34 s switch."""
    import lstmac as L
    from lstmac.paper.evaluation import evaluate_models

    design = L.ClosedLoopDesign.from_plant("b747")
    act = L.SaturatingActuator.from_limits(design.plant.limits)
    from lstmac.config import build_ann, experiment_defaults, load_config

    ann = build_ann(load_config(None, {}, base=experiment_defaults("reproduce")).controller.ann, design)
    ev = evaluate_models(design, ann, {}, actuator=act, scales={"large": 1.0}, duration=60.0, oracle=True)
    win = ev.metrics["large"]["windows"]["0-60"]
    at34 = next(sw for sw in win["oracle"]["switches"] if sw["t"] == 34.0)
    assert at34["peak_e_q_deg"] < 0.597
    assert win["oracle"]["peak_e_q_deg"] < win["ann"]["peak_e_q_deg"]
    assert math.isfinite(win["oracle"]["rms_e_q_deg"]) and win["oracle"]["rms_u_lstm_deg"] is None
