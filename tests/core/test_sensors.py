"""The "real" setting's models: actuator lag, transport delay, sensor noise (lstmac.core.sensors)."""

import math

import numpy as np
import pytest
import scipy.linalg as sla

import lstmac as L
from lstmac.config import build, load_config
from lstmac.config.settings import setting_models

DEG = math.pi / 180


def _exact_with_lag(d, tau, amplitude, t_step, dt, n_steps):
    """Samples of [x; delta]' = [[A, B], [-K/tau, -1/tau]] [x; delta] + [B_m; 0] r, exactly."""
    n = d.A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n] = d.A
    M[:n, n] = d.B[:, 0]
    M[n, :n] = -d.K[0] / tau
    M[n, n] = -1.0 / tau
    M[:n, n + 1] = d.B_m[:, 0]
    E = sla.expm(M * dt)
    z = np.zeros(n + 2)
    out = np.empty((n_steps + 1, n + 1))
    for k in range(n_steps + 1):
        out[k] = z[: n + 1]
        z[n + 1] = amplitude if (k + 0.5) * dt >= t_step else 0.0
        z = E @ z
    return out


def test_actuator_lag_equals_the_exact_first_order_servo(b747_design):
    tau = 0.05
    sim = L.Simulator(b747_design, [], actuator=L.IdealActuator(lag=tau))
    recs, _ = sim.rollout(L.Uncertainty.none(), duration=5.0, record=("x", "u"))
    exact = _exact_with_lag(b747_design, tau, 0.1, 1.0, 0.01, 500)
    assert np.max(np.abs(recs["x"] - exact[:, :3])) < 1e-6
    assert np.max(np.abs(recs["u"][:, 0] - exact[:, 3])) < 1e-6
    plain, _ = L.Simulator(b747_design, []).rollout(L.Uncertainty.none(), duration=5.0, record=("x",))
    assert np.max(np.abs(recs["x"] - plain["x"])) > 1e-4  # the lag changes the response


def test_lag_after_the_limiter_keeps_the_limits(b747_design):
    lim = b747_design.plant.limits
    act = L.SaturatingActuator.from_limits(lim, lag=0.05)
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], actuator=act)
    recs, _ = sim.rollout(L.get_uncertainty("paper-test"), duration=10.0, record=("u",))
    u = recs["u"][:, 0]
    assert u.min() >= lim.u_min[0] - 1e-12 and u.max() <= lim.u_max[0] + 1e-12
    assert np.max(np.abs(np.diff(u))) / 0.01 <= lim.rate_max[0] * (1 + 1e-9)


def test_command_delay_hands_the_actuator_the_command_of_d_steps_ago(b747_design, short_schedule):
    d_steps = 3
    sens = L.Sensors(delay=d_steps * 0.01, delay_on="command", n_p=2)
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)], sensors=sens)
    recs, _ = sim.rollout(short_schedule, duration=3.0, record=("u", "u_cmd"))
    u, cmd = recs["u"][:, 0], recs["u_cmd"][:, 0]
    assert np.array_equal(u[d_steps:], cmd[:-d_steps])
    assert np.all(u[:d_steps] == 0.0)


def test_measurement_delay_feeds_the_controller_the_delayed_plant_state(b747_design, short_schedule):
    d_steps = 2
    sens = L.Sensors(delay=d_steps * 0.01, delay_on="measurement", n_p=2)
    sim = L.Simulator(b747_design, [], sensors=sens)
    recs, _ = sim.rollout(short_schedule, duration=5.0, record=("x", "u_bl"))
    x, u_bl = recs["x"], recs["u_bl"][:, 0]
    K = b747_design.K[0]
    expected = -(x[:-d_steps, :2] @ K[:2]) - x[d_steps:, 2] * K[2]
    assert np.allclose(u_bl[d_steps:], expected, atol=1e-13)


def test_noise_is_band_limited_with_the_given_std_and_seeded(b747_design):
    std = np.array([0.05 * DEG, 0.1 * DEG])
    sens = L.Sensors(std, bandwidth_hz=10.0, n_p=2)
    sim = L.Simulator(b747_design, [], sensors=sens)
    recs, _ = sim.rollout(L.Uncertainty.none(), duration=60.0, record=("x", "x_m", "e"), seeds=[4])
    noise = recs["e"] - (recs["x"] - recs["x_m"])  # the controllers see x + [n; 0]
    assert np.allclose(noise[:, 2], 0.0)
    n = noise[:, :2]
    assert np.allclose(n.std(axis=0), std, rtol=0.08)
    a = sens.noise_factor(0.01)
    lag1 = np.array([np.corrcoef(n[:-1, i], n[1:, i])[0, 1] for i in range(2)])
    assert np.allclose(lag1, a, atol=0.05)
    again, _ = sim.rollout(L.Uncertainty.none(), duration=60.0, record=("e",), seeds=[4])
    other, _ = sim.rollout(L.Uncertainty.none(), duration=60.0, record=("e",), seeds=[5])
    assert np.array_equal(again["e"], recs["e"])
    assert not np.allclose(other["e"], recs["e"])


def test_noise_reaches_the_integrator_but_not_the_plant(b747_design):
    sens = L.Sensors([0.0, 0.5 * DEG], n_p=2)
    noisy, _ = L.Simulator(b747_design, [], sensors=sens).rollout(
        L.Uncertainty.none(), duration=10.0, record=("x", "u_bl")
    )
    clean, _ = L.Simulator(b747_design, []).rollout(L.Uncertainty.none(), duration=10.0, record=("x", "u_bl"))
    # the integrator integrates the measured q, so the true states differ, but stay close
    diff = np.abs(noisy["x"] - clean["x"]).max(axis=0)
    assert diff[2] > 0 and diff.max() < 0.05


def test_perfect_sensors_change_nothing(b747_design, short_schedule):
    base = L.Simulator(b747_design, [])
    same = L.Simulator(b747_design, [], sensors=L.Sensors(n_p=2))
    a, _ = base.rollout(short_schedule, duration=3.0, record=("x", "u", "e"))
    b, _ = same.rollout(short_schedule, duration=3.0, record=("x", "u", "e"))
    assert all(np.array_equal(a[k], b[k]) for k in a)


def test_bad_sensor_settings_are_named(b747_design):
    with pytest.raises(L.ConfigError, match="noise_std"):
        L.Sensors([0.1, 0.2, 0.3], n_p=2)
    with pytest.raises(L.ConfigError, match="whole number of steps"):
        L.Simulator(b747_design, [], sensors=L.Sensors(delay=0.015, n_p=2))
    with pytest.raises(L.ConfigError, match="delay_on"):
        L.Sensors(delay=0.01, delay_on="plant")
    with pytest.raises(L.ConfigError, match="lag"):
        L.IdealActuator(lag=-0.1)


def test_the_three_settings_from_a_config(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('setting = "real"\n[simulation]\nduration = 2.0\n')
    exp = build(load_config(p))
    assert isinstance(exp.actuator, L.SaturatingActuator) and exp.actuator.lag > 0
    assert exp.simulator.sensors is not None and exp.simulator.sensors.noisy
    act, sens = setting_models(exp.plant, "limits")
    assert isinstance(act, L.SaturatingActuator) and act.lag == 0 and sens is None
    p.write_text('setting = "real"\n[sensors]\ndelay = 0.02\n')
    with pytest.raises(L.ConfigError, match="not both"):
        build(load_config(p))
    p.write_text("[actuator]\nlag = 0.03\n[sensors]\ndelay = 0.02\nnoise_std = [0.001, 0.002]\n")
    exp = build(load_config(p))
    assert exp.actuator.lag == 0.03 and exp.simulator.sensors.delay == 0.02


def test_training_runs_its_loops_with_the_configs_sensors(tmp_path, monkeypatch):
    from lstmac.config import Config
    from lstmac.training.runs import experiment_for_training

    exp = experiment_for_training(Config(setting="real"))
    assert exp.simulator.sensors is not None and exp.actuator.lag > 0
    from lstmac.training import TrainHyperparams
    from lstmac.training.trainer import Trainer

    # the loops are what this reads: not their compiled kernels, nor the validation reference they would run
    monkeypatch.setattr(Trainer, "_build", lambda self: None)
    monkeypatch.setattr(Trainer, "_ann_only_reference", lambda self: None)
    tr = Trainer(
        exp.design,
        exp.components[0],
        (-np.ones(3), np.ones(3)),
        L.get_uncertainty("paper-train"),
        TrainHyperparams.defaults(),
        [0],
        actuator=exp.actuator,
        sensors=exp.simulator.sensors,
    )
    assert all(sim.sensors is exp.simulator.sensors for sim in (tr.sim, tr.train_sim))


def test_metrics_use_the_true_error_where_the_controllers_see_a_measured_one(b747_design):
    sens = L.Sensors([0.0, 0.5 * DEG], n_p=2)
    res = L.Simulator(b747_design, [], sensors=sens).run(L.Uncertainty.none(), duration=5.0)
    true_q = res.signals["x"][:, 1] - res.signals["x_m"][:, 1]
    seen_q = res.signals["e"][:, 1]
    assert not np.allclose(true_q, seen_q)
    met = res.metrics([(0.0, 5.0)])["windows"]["0-5"]
    assert met["peak_e_q"] == pytest.approx(np.abs(true_q).max())
    assert np.array_equal(res.error("q"), true_q)


def test_a_setting_refuses_actuator_options_beside_it(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('setting = "ideal"\n[actuator]\nsaturation = true\n')
    with pytest.raises(L.ConfigError, match="saturation"):
        build(load_config(p))
    with pytest.raises(L.ConfigError, match="half the step"):
        L.Simulator(L.ClosedLoopDesign.from_plant("b747"), [], actuator=L.IdealActuator(lag=0.002))
