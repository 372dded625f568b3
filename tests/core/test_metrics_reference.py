import numpy as np
import pytest

import lstmac as L
from lstmac.core.metrics import energy_shares


def test_energy_shares_separate_frequencies():
    dt = 0.01
    t = np.arange(0, 200, dt)
    low, high = energy_shares(np.sin(2 * np.pi * 0.02 * t), dt, 0.2)
    assert low > 0.95 and high < 0.05
    low, high = energy_shares(np.sin(2 * np.pi * 3.0 * t), dt, 0.2)
    assert high > 0.95
    assert np.isnan(energy_shares(np.zeros(100), dt, 0.2)[0])


def _fake_result(design, e_q, dt=0.01):
    n = e_q.size
    t = np.arange(n) * dt
    zeros = np.zeros((n, 1))
    sig = {
        "t": t,
        "x": np.zeros((n, 3)),
        "x_m": np.zeros((n, 3)),
        "e": np.zeros((n, 3)),
        "r": zeros,
        "u_bl": zeros,
        "u_ad": zeros,
        "v": zeros,
        "u_lstm": zeros,
        "f_hat": zeros,
        "u_cmd": zeros,
        "u": zeros,
        "f": zeros,
        "rate_sat": zeros,
        "mag_sat": zeros,
        "segment": np.zeros(n, int),
    }
    sig["e"][:, 1] = e_q
    sig["x"][:, 1] = e_q  # a real run has e = x - x_m (the metrics take x - x_m: with sensors e is measured)
    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 5, "x1"), (5, 10, "x2")], ("alpha", "q"))
    return L.SimulationResult(sig, design, unc, L.Step(0.1), dt)


def test_peak_and_settling_after_switches(b747_design):
    dt = 0.01
    t = np.arange(0, 10 + dt / 2, dt)
    e_q = np.where(t >= 2, 0.05 * np.exp(-2 * (t - 2)) * np.cos(3 * (t - 2)), 0.0)
    res = _fake_result(b747_design, e_q, dt)
    m = res.metrics(windows=[(0, 10)])
    sw = m["switches"]
    assert [s["t"] for s in sw] == [2.0, 5.0]
    assert sw[0]["peak_e_q"] == pytest.approx(0.05)
    band = 0.02 * 0.1
    # analytic: last time |0.05 e^{-2 tau} cos 3tau| > band
    tau = t[(t >= 2) & (t < 5)] - 2
    outside = np.nonzero(np.abs(0.05 * np.exp(-2 * tau) * np.cos(3 * tau)) > band)[0]
    assert sw[0]["settling_time_e_q"] == pytest.approx(tau[outside[-1] + 1])
    assert m["rms_e_q"] == pytest.approx(np.sqrt(np.mean(e_q**2)))
    assert m["peak_e_q_deg"] == pytest.approx(np.rad2deg(0.05))


def test_never_settling_is_null(b747_design):
    t = np.arange(0, 10.005, 0.01)
    e_q = np.where(t >= 2, 0.01, 0.0)
    m = L.SimulationResult.metrics(_fake_result(b747_design, e_q))
    assert m["switches"][0]["settling_time_e_q"] is None and m["unsettled_switches_e_q"] == 2


def test_reference_commands():
    import jax.numpy as jnp

    step = L.Step(0.1, 1.0)
    assert float(step(jnp.asarray(0.99))[0]) == 0.0 and float(step(jnp.asarray(1.0))[0]) == 0.1
    # the step level inside an integration step follows its midpoint
    assert float(step(jnp.asarray(1.0), jnp.asarray(0.995))[0]) == 0.0
    sq = L.SquareWave(0.2, period=4.0, t_start=1.0)
    assert [float(sq(jnp.asarray(t))[0]) for t in (0.5, 1.5, 3.5, 5.5)] == [0.0, 0.2, -0.2, 0.2]
    db = L.Doublet(0.1, t_start=1.0, width=2.0)
    assert [float(db(jnp.asarray(t))[0]) for t in (0.5, 2.0, 4.0, 6.0)] == [0.0, 0.1, -0.1, 0.0]
    cu = L.CustomReference("0.1*sin(t)")
    assert float(cu(jnp.asarray(1.0))[0]) == pytest.approx(0.1 * np.sin(1.0))
    assert float(cu.amplitude[0]) == pytest.approx(0.1, rel=1e-3)
    with pytest.raises(L.ExpressionError, match="unknown name 'x1'"):
        L.CustomReference("x1*t")


def test_to_dataframe_and_plots(b747_design, short_schedule):
    import matplotlib.pyplot as plt

    res = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)]).run(short_schedule, duration=8.0)
    df = res.to_dataframe()
    assert len(df) == 801 and np.allclose(df["e_q"], res.error("q"))
    figs = res.plot(zoom=(2.0, 4.0))
    assert set(figs) == {"tracking", "errors", "controls"}
    assert len(figs["errors"].axes) >= 2
    for fig in figs.values():
        plt.close(fig)


def test_a_run_s_metrics_and_its_batch_metrics_share_names_units_and_values(b747_design, short_schedule):
    """One set of names: every key the batch metrics (the tables') share with a run's metrics.json holds the
    same quantity in the same unit (SI bare, degrees under ``_deg``)."""
    from lstmac.core.metrics import run_metrics, shown

    act = L.SaturatingActuator.from_limits(b747_design.plant.limits)
    res = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], actuator=act).run(short_schedule, duration=8.0)
    one = res.metrics(windows=[])
    batch = run_metrics(res.signals, np.array([-1]), design=b747_design, dt=res.dt)
    shared = sorted(set(one) & set(batch))
    expected = {f"{k}{u}" for k in ("peak_e_alpha", "rms_e_alpha", "peak_e_q", "rms_e_q") for u in ("", "_deg")}
    expected |= {f"{k}{u}" for k in ("peak_rate_u", "total_variation_u") for u in ("", "_deg")} | {"frac_rate_sat"}
    assert expected <= set(shared)
    for key in shared:
        assert batch[key][0] == pytest.approx(one[key], rel=1e-12, abs=1e-15), key
    assert one["frac_rate_sat"] > 0  # the limits bind: the rate share is compared on something
    # the tracked output (q) under its own name, and the shown column its degrees
    assert batch["peak_e_y"][0] == batch["peak_e_q"][0] and shown("peak_e_y", batch) == "peak_e_y_deg"
