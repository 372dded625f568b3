"""End to end: `lstmac reproduce --quick` (a handful of episodes; the real numbers are in report.md of a full run)."""

import json
import math

import pytest

from lstmac.cli import main


@pytest.mark.slow
def test_reproduce_quick_writes_the_report(tmp_path):
    out = tmp_path / "rep"
    assert main(["reproduce", "--quick", "--quiet", "--out", str(out)]) == 0
    report = (out / "report.md").read_text()
    for heading in (
        "## Headline",
        "## Comparison tables",
        "## Oscillation after the switches",
        "## Per-segment comparison",
        "## Training stability",
        "## Frequency roles",
        "## Saturation study",
        "## Stability (Theorem 1",
    ):
        assert heading in report
    figs = {p.name for p in (out / "figures").iterdir()}
    assert {
        "tracking_large.png",
        "errors_small.png",
        "controls_large.png",
        "learning_curves.png",
        "spectra.png",
        "saturation_controls.png",
        "saturation_tracking.png",
        "saturation_errors.png",
        "lyapunov.png",
    } <= figs
    for fig in figs:
        assert f"figures/{fig}" in report or fig.startswith("errors_small_110")
    comp = json.loads((out / "comparison.json").read_text())
    assert set(comp["summary"]) == {"small", "large"} and set(comp["summary"]["large"]) == {"0-60", "0-110"}
    assert len(comp["training"]["seeds"]) == 2
    # the saturation study reads every controller against the perfect-knowledge canceller
    sat = json.loads((out / "studies.json").read_text())["saturation"]
    assert "oracle" in sat["table"] and "oracle" in sat["switch_peaks"]
    assert 0.4 < sat["table"]["oracle"]["peak_e_q_deg"] < 0.7  # SPEC section 3: about 0.5 deg/s
    medians = [v["median"] for v in sat["peak_e_q_ratio_to_oracle"].values()]
    per_switch = [r for rows in sat["switch_ratios_to_oracle"].values() for r in rows if r is not None]
    assert medians and per_switch and all(math.isfinite(r) and r >= 0.9 for r in medians + per_switch)
    section = report[report.index("## Saturation study") : report.index("## Stability")]
    assert "| oracle (perfect knowledge) |" in section and "| peak abs(e_q) / oracle's |" in section
    for text in (report, json.dumps(sat)):
        assert "rate-limit floor" not in text and "within a few per cent" not in text
    stab = json.loads((out / "stability.json").read_text())
    assert stab["paper_settings"]["assumptions_hold"] is False
    assert stab["theorem_configuration"]["assumptions_hold"] is True
    assert (out / "train" / "seed-0" / "model" / "model.json").exists()
    assert (out / "train_rate_info" / "seed-1" / "model" / "model.json").exists()
    run = json.loads((out / "run.json").read_text())
    assert run["quick"] is True and "git_revision" in run and run["timings"]["total_s"] > 0


def test_a_study_run_beside_hands_back_its_value_or_its_error():
    """The saturation study runs in a thread beside the others: its result or its error reaches the caller."""
    from lstmac.paper.reproduce import _Beside

    assert _Beside(lambda: 42).result() == 42
    with pytest.raises(ZeroDivisionError):
        _Beside(lambda: 1 / 0).result()
