"""The limit a measuring controller can reach: the bounds told of each switch late
(``oracle-measured``, ``mpc-measured``), their certificates, the switches where the canceller runs into
the limits, and the sampling of the controllers (``[simulation] sampling``).  Short runs: the real
numbers are in benchmarks/references.py and docs/benchmark.md."""

from __future__ import annotations

import numpy as np
import pytest

import lstmac as L
from lstmac.bounds.certificates import authority_bound, peak_certificates
from lstmac.bounds.mpc import MPC, MeasuredMPC
from lstmac.bounds.oracle import MeasuredOracle
from lstmac.config.assembly import build
from lstmac.config.settings import setting_models
from lstmac.experiments.benchmark import run_benchmark
from lstmac.experiments.setup import controller_config, run_metrics

DT = 0.01
SMALL_MPC = {"horizon": 0.15, "moves": 4, "iterations": 2, "sweeps": 10}


def _switches(design):
    """Two switches on the step grid (at 1 s and 2 s): three functions of the state."""
    return L.Uncertainty.from_expressions(
        [(0.0, 1.0, "0.02*x1"), (1.0, 2.0, "-0.1*exp(x1*x2)"), (2.0, 4.0, "0.05")],
        design.plant.state_names,
        name="two-switches",
    )


def _run(design, comps, setting="ideal", duration=3.0, sampling="stage"):
    act, sens = setting_models(design.plant, setting)
    sim = L.Simulator(design, comps, actuator=act, sensors=sens, sampling=sampling)
    unc = _switches(design)
    rec, _ = sim.rollout(unc, duration=duration)
    return rec, sim, unc


@pytest.mark.parametrize("late", [1, 2])
def test_the_measured_canceller_runs_on_the_previous_function_for_late_steps(b747_design, late):
    rec, _, _ = _run(b747_design, [MeasuredOracle(late)])
    f, f_hat = rec["f"][:, 0], rec["f_hat"][:, 0]
    for k0 in (100, 200):  # the switches at 1 s and 2 s
        # before the switch and from `late` steps after it, it knows f
        np.testing.assert_allclose(f_hat[k0 - 5 : k0], f[k0 - 5 : k0], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(
            f_hat[k0 + late : k0 + late + 5], f[k0 + late : k0 + late + 5], rtol=1e-12, atol=1e-15
        )
        # the first `late` steps of the new segment: the old segment's function, at the state now
        assert np.all(np.abs(f_hat[k0 : k0 + late] - f[k0 : k0 + late]) > 1e-4)
    # after the switch at 2 s to the constant 0.05, the middle segment's -0.1 exp(alpha q) at the state then
    x = rec["x"][200 : 200 + late]
    np.testing.assert_allclose(f_hat[200 : 200 + late], -0.1 * np.exp(x[:, 0] * x[:, 1]), rtol=1e-9)


def test_told_late_costs_peak_error_and_each_sample_costs_more(b747_design):
    peaks = []
    for comps in ([L.Oracle()], [MeasuredOracle(1)], [MeasuredOracle(2)]):
        rec, _, _ = _run(b747_design, comps, setting="limits")
        peaks.append(float(run_metrics(rec, np.array([-1]), design=b747_design, dt=DT)["peak_e_y"][0]))
    assert peaks[0] < peaks[1] < peaks[2]


@pytest.mark.slow  # two receding-horizon bounds compiled: 14-20 s on 2 cores
def test_measured_mpc_predicts_with_the_late_function_and_is_the_ratio_of_x_measured(b747_design):
    unc = _switches(b747_design)
    tuned = {"mpc": {"mpc": SMALL_MPC}, "mpc-measured": {"mpc-measured": SMALL_MPC}}
    res = run_benchmark(
        controllers=["oracle", "oracle-measured", "mpc", "mpc-measured"],
        setting="limits",
        schedules=[unc],
        schedule_name="two switches",
        duration=2.5,
        tuned=tuned,
    )
    rows = {r["controller"]: r for r in res.summary()}
    assert rows["mpc-measured"]["peak_e_y_x_measured"] == 1.0
    assert rows["mpc"]["peak_e_y_x_measured"] < 1.0  # told at once is a bound below it
    assert rows["oracle-measured"]["peak_e_y_median"] > rows["oracle"]["peak_e_y_median"]
    table = res.table_markdown()
    assert "peak x measured" in table and "peak x mpc" in table
    assert res.get("mpc-measured").config == {
        "mpc-measured": {**MeasuredMPC(b747_design).config.model_dump(), **SMALL_MPC}
    }


def test_measured_bounds_refuse_a_bad_late(b747_design):
    with pytest.raises(L.ConfigError, match="1 and 2 samples late"):
        L.Simulator(b747_design, [MeasuredOracle(1), MeasuredMPC(b747_design, late=2)])
    with pytest.raises(L.ConfigError, match="late"):
        MeasuredOracle(0)
    with pytest.raises(L.ConfigError, match="late"):
        L.controllers.registry.config_for("mpc-measured", {"late": -1})


@pytest.mark.slow
def test_the_certificate_told_late_is_no_lower_than_told_at_once(b747_design):
    pytest.importorskip("cvxpy")
    rec, sim, unc = _run(b747_design, [MPC(b747_design, **SMALL_MPC)], setting="limits", duration=2.5)
    at_once = {c.segment: c for c in peak_certificates(sim, unc, rec, duration=2.5)}
    late = {c.segment: c for c in peak_certificates(sim, unc, rec, duration=2.5, late=1)}
    assert set(late) == set(at_once) and late
    for seg, c in late.items():
        assert c.late == 1 and at_once[seg].late == 0
        assert c.minimum >= at_once[seg].minimum * (1 - 1e-6)
        assert c.minimum <= c.peak * (1 + 1e-6)  # the run itself is one such input
    with pytest.raises(L.ConfigError, match="late"):
        peak_certificates(sim, unc, rec, duration=2.5, late=-1)


def test_authority_bound_names_the_segments_where_the_canceller_saturates(b747_design):
    unc = _switches(b747_design)
    n = 301
    rate, mag = np.zeros((n, 1)), np.zeros((n, 1))
    rate[150] = 1.0  # inside the second segment (1-2 s)
    assert authority_bound({"rate_sat": rate, "mag_sat": mag}, unc, duration=3.0, dt=DT) == {
        0: False,
        1: True,
        2: False,
    }
    mag[200] = -1.0  # the first step of the third
    assert authority_bound({"rate_sat": rate, "mag_sat": mag}, unc, duration=3.0, dt=DT)[2]
    with pytest.raises(L.ConfigError, match="mag_sat"):
        authority_bound({"rate_sat": rate}, unc, duration=3.0, dt=DT)


def test_step_sampling_holds_every_command_over_the_step(b747_design):
    ann = L.AdaptiveNN(b747_design)
    stage, _, _ = _run(b747_design, [ann], sampling="stage", duration=2.0)
    step, _, _ = _run(b747_design, [ann], sampling="step", duration=2.0)
    # the recorded command is the one at t_k in both; the runs differ once the state moves inside the steps
    assert not np.allclose(stage["x"], step["x"], rtol=0, atol=1e-12)
    # held: the canceller's command equals -f at the sample, and without limits the error is that of a hold
    orc, _, _ = _run(b747_design, [L.Oracle()], sampling="step", duration=2.0)
    orc_stage, _, _ = _run(b747_design, [L.Oracle()], sampling="stage", duration=2.0)
    e_step = np.max(np.abs(orc["e"]))
    e_stage = np.max(np.abs(orc_stage["e"]))
    assert e_stage < 1e-9 < e_step


def test_sampling_is_the_settings_default_and_refuses_a_bad_value(b747_design):
    assert build(controller_config("b747", "l1", "real")).simulator.sampling == "step"
    assert build(controller_config("b747", "l1", "limits")).simulator.sampling == "stage"
    assert build(controller_config("b747", "l1", "ideal")).simulator.sampling == "stage"
    with pytest.raises(L.ConfigError, match="sampling"):
        L.Simulator(b747_design, [], sampling="continuous")
    cfg = L.load_config(None, {"setting": "real", "simulation": {"sampling": "stage"}})
    assert build(cfg).simulator.sampling == "stage"
    with pytest.raises(L.ConfigError, match="sampling"):
        L.load_config(None, {"simulation": {"sampling": "sometimes"}})
