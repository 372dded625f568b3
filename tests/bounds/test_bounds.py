"""The benchmark's bounds with perfect knowledge: the causal limit ``mpc`` and the best input
sequence ``clairvoyant``, each a controller kind like any other, and the peak certificates (short
runs: the real numbers are in benchmarks/references.py and docs/benchmark.md)."""

from __future__ import annotations

import numpy as np
import pytest

import lstmac as L
from lstmac.bounds.clairvoyant import Clairvoyant
from lstmac.bounds.mpc import MPC
from lstmac.cli import main
from lstmac.config.settings import setting_models
from lstmac.experiments.benchmark import run_benchmark
from lstmac.experiments.setup import run_metrics

DT = 0.01
DURATION = 2.6  # the command step at 1 s and the switch to -0.1 exp(alpha q) at 2 s
SMALL_MPC = {"horizon": 0.15, "moves": 4, "iterations": 2, "sweeps": 10}


def _switch(design):
    """paper-test's first switch alone (one function after 2 s: the bounds compile one branch)."""
    return L.Uncertainty.from_expressions(
        [(0.0, 2.0, "0"), (2.0, 8.0, "-0.1*exp(x1*x2)")], design.plant.state_names, name="first-switch"
    )


def _run(design, comps, setting="limits", duration=DURATION):
    act, sens = setting_models(design.plant, setting)
    sim = L.Simulator(design, comps, actuator=act, sensors=sens)
    unc = _switch(design)
    rec, _ = sim.rollout(unc, duration=duration)
    met = {k: float(v[0]) for k, v in run_metrics(rec, np.array([-1]), design=design, dt=DT).items()}
    return met, rec, sim, unc


@pytest.fixture(scope="module")
def limits_runs(b747_design):
    return {
        name: _run(b747_design, comps)
        for name, comps in (("baseline", []), ("oracle", [L.Oracle()]), ("mpc", [MPC(b747_design, **SMALL_MPC)]))
    }


def test_mpc_beats_the_canceller_on_rms_and_its_peak_is_certified_least(limits_runs, b747_design):
    pytest.importorskip("cvxpy")
    from lstmac.bounds.certificates import peak_certificates

    mpc, rec, sim, unc = limits_runs["mpc"]
    assert mpc["rms_e_y"] < limits_runs["oracle"][0]["rms_e_y"] < limits_runs["baseline"][0]["rms_e_y"]
    rate = float(b747_design.plant.limits.rate_max[0])
    assert np.max(np.abs(np.diff(rec["u"][:, 0]))) <= rate * DT * (1 + 1e-9)
    for name in ("mpc", "oracle"):
        _, rec, sim, unc = limits_runs[name]
        (cert,) = peak_certificates(sim, unc, rec, duration=DURATION)  # the switch at 2 s
        assert cert.start == 2.0 and cert.minimum <= cert.peak * (1 + 1e-9)
        assert cert.ratio < 1.01  # the rate-limited catch-up: nobody can do better from there


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_clairvoyant_is_verified_in_the_plain_loop_and_beats_the_causal_bounds(limits_runs, b747_design):
    pytest.importorskip("cvxpy")
    best, _, sim, _ = _run(b747_design, [Clairvoyant(b747_design, laws=["held"])])
    (report,) = sim.plan_reports
    assert report["verified"] and report["error_mismatch_relative"] < 1e-7 and report["rate_excess"] <= 1e-15
    assert best["rms_e_y"] < 0.5 * limits_runs["mpc"][0]["rms_e_y"]
    assert np.isclose(report["value"], best["rms_e_y"] ** 2, rtol=1e-6)  # SI, as the planner optimises
    accepted = [h["objective"] for h in report["history"] if h["accepted"]]
    assert accepted == sorted(accepted, reverse=True) and len(accepted) >= 2
    # the peak objective (its exact epigraph form) lowers the peak below the RMS optimum's
    peak, _, _, _ = _run(b747_design, [Clairvoyant(b747_design, objective="peak", laws=["held"])])
    assert peak["peak_e_y"] < best["peak_e_y"]
    # over the baseline's feedback (for unstable plants): verified too, and as good to a few per cent
    fb, _, fsim, _ = _run(b747_design, [Clairvoyant(b747_design, laws=["baseline"])])
    assert fsim.plan_reports[0]["verified"] and fb["rms_e_y"] < 0.5 * limits_runs["mpc"][0]["rms_e_y"]
    assert fsim.plan_reports[0]["law"] == "baseline"


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_where_the_limits_barely_bind_the_clairvoyant_keeps_the_canceller_family_and_is_below_it(b747_design):
    """No held command matches the stage-evaluated canceller where the limits barely bind: the
    clairvoyant searches both families and keeps the better, so it is never above the canceller."""
    pytest.importorskip("cvxpy")
    small = L.Uncertainty.from_expressions(
        [(0.0, 2.0, "0"), (2.0, 8.0, "-0.01*exp(x1*x2)")], b747_design.plant.state_names, name="small-switch"
    )

    def run(comps):
        act, sens = setting_models(b747_design.plant, "limits")
        sim = L.Simulator(b747_design, comps, actuator=act, sensors=sens)
        rec, _ = sim.rollout(small, duration=DURATION)
        met = {k: float(v[0]) for k, v in run_metrics(rec, np.array([-1]), design=b747_design, dt=DT).items()}
        return met, sim, rec

    from lstmac.bounds.certificates import peak_certificates

    oracle, osim, orec = run([L.Oracle()])
    # the certificate searches the canceller's family too: never above the canceller's own peak
    (cert,) = peak_certificates(osim, small, orec, duration=DURATION, iterations=3)
    assert cert.minimum <= cert.peak * (1 + 1e-9)
    (held,) = peak_certificates(osim, small, orec, duration=DURATION, iterations=3, laws=("held",))
    assert held.minimum > cert.minimum
    best, sim, _ = run([Clairvoyant(b747_design, iterations=5)])
    (report,) = sim.plan_reports
    # the canceller's family runs first; exact here (no limit binds), so the held family is not needed
    assert report["verified"] and report["law"] == "canceller" and report["laws_not_needed"] == ["held"]
    assert best["rms_e_y"] <= oracle["rms_e_y"] * (1 + 1e-9)
    held, hsim, _ = run([Clairvoyant(b747_design, iterations=5, laws=["held"])])
    assert hsim.plan_reports[0]["verified"] and held["rms_e_y"] > 100 * best["rms_e_y"]  # no held command matches it
    with pytest.raises(ValueError, match="laws"):
        Clairvoyant(b747_design, feedback=True)


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_the_bounds_run_in_the_benchmark_and_the_tables_give_ratios_to_them(tmp_path, b747_design):
    pytest.importorskip("cvxpy")
    unc = _switch(b747_design)
    res = run_benchmark(
        controllers=["oracle", "mpc", "clairvoyant"],
        setting="real",
        schedules=[unc],
        schedule_name="first switch",
        duration=2.5,
        tuned={
            "mpc": {"mpc": {"horizon": 0.05, "moves": 2, "iterations": 1, "sweeps": 5}},
            "clairvoyant": {"clairvoyant": {"iterations": 2}},
        },
    )
    table = res.table_markdown()
    for col in ("peak x oracle", "RMS x mpc", "peak x clairvoyant"):
        assert col in table
    rows = {r["controller"]: r for r in res.summary()}
    assert rows["mpc"]["rms_e_y_x_mpc"] == 1.0
    assert all(np.isfinite(rows[k]["rms_e_y_median"]) for k in rows)
    assert main(["benchmark", "--controllers", "mpc", "mpc", "--out", str(tmp_path / "b")]) == 2  # a kind like any


def test_the_bounds_refuse_bad_settings_naming_them(b747_design):
    with pytest.raises(L.ConfigError, match="horizon"):
        MPC(b747_design, horizon=-1.0)
    with pytest.raises(L.ConfigError, match="objective"):
        Clairvoyant(b747_design, objective="max")
    act, sens = setting_models(b747_design.plant, "real")
    sim = L.Simulator(b747_design, [MPC(b747_design, horizon=0.01)], actuator=act, sensors=sens)
    with pytest.raises(L.ConfigError, match="does not reach past the command delay"):
        sim.rollout(L.get_uncertainty("paper-test"), duration=1.0)


def test_the_block_diagonal_of_the_linearised_steps_is_scipy_s_entry_for_entry():
    """The clairvoyant's QP reads the same matrix as with ``scipy.sparse.block_diag`` (so the same
    solution to the bit): the same index arrays and values, its explicit zeros kept."""
    import scipy.sparse as sp

    from lstmac.bounds._trajopt import _block_diag

    rng = np.random.default_rng(3)
    for k, r, c in ((1, 8, 8), (50, 8, 1), (40, 6, 2)):
        blocks = rng.normal(size=(k, r, c))
        blocks[:, 1, :] = 0.0  # rows of zeros, as the integrator's have
        ours, theirs = _block_diag(blocks), sp.block_diag(list(blocks), format="csr")
        assert ours.shape == theirs.shape and ours.nnz == theirs.nnz == k * r * c
        for a in ("indptr", "indices", "data"):
            assert np.array_equal(getattr(ours, a), getattr(theirs, a)), a
