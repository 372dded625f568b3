"""The sampled-data flight-control peers: INDI, the extended-state observer and the Kalman-filter
disturbance observer (lstmac.controllers.indi, .eso, .kf_dob), checked on short loops."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.config.settings import setting_models
from lstmac.controllers._observer import Nominal
from lstmac.controllers.eso import ExtendedStateObserver, error_matrix, eso_gains
from lstmac.controllers.indi import INDI, butterworth
from lstmac.controllers.kf_dob import KalmanDisturbanceObserver, kalman_gain
from lstmac.controllers.registry import build_component
from lstmac.core.component import BuildContext

F0 = 0.05


@pytest.fixture(scope="module")
def step_f():
    """f = 0 until 2 s, then a constant 0.05 (matched)."""
    return L.Uncertainty.from_expressions([(0, 2, "0"), (2, 6, str(F0))], ("alpha", "q"))


@pytest.mark.parametrize("kind, name", [("indi", "indi"), ("eso", "eso"), ("kf-dob", "kfdob")])
def test_each_estimate_converges_to_a_constant_matched_uncertainty(b747_design, step_f, kind, name):
    comp = build_component(kind, {}, BuildContext(b747_design, 0.01))  # the defaults of the config
    res = L.Simulator(b747_design, [comp]).run(step_f, duration=6.0)
    late = res.t > 5.0
    assert np.max(np.abs(res[f"f_hat_{name}"][late, 0] - F0)) < 1e-3
    assert np.allclose(res[f"u_{name}"], -res[f"f_hat_{name}"], rtol=0, atol=1e-15)
    assert np.array_equal(res["f_hat"], res[f"f_hat_{name}"])
    assert np.allclose(res["u_cmd"], res["u_bl"] + res[f"u_{name}"], rtol=0, atol=1e-15)
    assert np.all(res[f"f_hat_{name}"][res.t < 0.005] == 0.0)  # zero initial estimate


def test_the_unfiltered_residual_is_f_one_step_after_a_switch(b747_design, step_f):
    indi = INDI(b747_design, dt=0.01, filter=False)
    res = L.Simulator(b747_design, [indi]).run(step_f, duration=3.0)
    i = int(np.searchsorted(res.t, 2.0 - 1e-9))
    fh = res["f_hat_indi"][:, 0]
    # the first sample after the switch sees the whole step: f, up to the baseline's motion inside the
    # step (sampling "stage": the held-input model is then off by about K (x_k - x_(k-1)) / 2)
    assert abs(fh[i + 1] - F0) < 0.01 * F0
    assert np.max(np.abs(fh[i + 1 :] - F0)) < 0.01 * F0
    assert np.max(np.abs(fh[:i])) < 0.01 * F0
    if "sampling" in inspect.signature(L.Simulator).parameters:
        # a command held over the step (a digital flight computer): the model is exact, so is the residual
        res = L.Simulator(b747_design, [indi], sampling="step").run(step_f, duration=3.0)
        fh = res["f_hat_indi"][:, 0]
        assert np.max(np.abs(fh[i + 1 :] - F0)) < 1e-9
        assert np.max(np.abs(fh[: i + 1])) < 1e-9


def test_the_eso_error_matrix_has_its_poles_at_beta_and_beta_squared(b747_design):
    for plant, omega, dt in ((b747_design, 30.0, 0.01), (L.ClosedLoopDesign.from_plant("wing-rock"), 200.0, 0.005)):
        nom = Nominal.of(plant, dt)
        n, m = nom.Gamma.shape
        L1, L2 = eso_gains(nom, omega, dt)
        eig = np.sort(np.linalg.eigvals(error_matrix(nom, np.vstack([L1, L2]))).real)
        beta = math.exp(-omega * dt)
        assert np.allclose(eig[: n - m], beta**2, rtol=1e-9)
        assert np.allclose(eig[n - m :], beta, rtol=1e-5)  # the defective double root
        assert len(eig) == n + m
    # the Kalman filter's error matrix is stable too
    nom = Nominal.of(b747_design, 0.01)
    K = kalman_gain(nom, 2, 0.01, 1.0, 1e-4, np.full(2, 1e-5))
    assert np.max(np.abs(np.linalg.eigvals(error_matrix(nom, K)))) < 1.0


def test_the_butterworth_filter_has_unit_gain_and_its_cutoff(b747_design):
    b, a = butterworth(60.0, 0.01)
    assert np.sum(b) / np.sum(a) == pytest.approx(1.0, rel=1e-12)
    z = np.exp(1j * 60.0 * 0.01)
    gain = abs(np.polyval(b, z) / np.polyval(a, z))
    assert gain == pytest.approx(1 / math.sqrt(2), rel=1e-9)  # prewarped: -3 dB at the cut-off


def _saturating_f():
    """An elevator-sized jump of f that saturates the b747's rate limit."""
    return L.Uncertainty.from_expressions([(0, 0.5, "0"), (0.5, 2, "-0.25"), (2, 3, "0.1")], ("alpha", "q"))


@pytest.mark.parametrize("hedging", [False, True])
def test_measured_and_modelled_positions_agree_where_the_model_is_exact(b747_design, hedging):
    unc = _saturating_f()
    act, _ = setting_models(b747_design.plant, "limits")
    runs = {}
    for sensors in (None, L.Sensors(None, delay=0.02, delay_on="command", n_p=2)):
        for position in ("measured", "modelled"):
            sim = L.Simulator(
                b747_design, [INDI(b747_design, position=position, hedging=hedging)], actuator=act, sensors=sensors
            )
            runs[sensors is None, position] = sim.run(unc, duration=3.0)
    for ideal_sensors in (True, False):
        a, b = runs[ideal_sensors, "measured"], runs[ideal_sensors, "modelled"]
        assert np.any(a["rate_sat"] != 0)  # the limits act
        assert np.allclose(a["x"], b["x"], rtol=0, atol=1e-12)
        assert np.allclose(a["u_indi"], b["u_indi"], rtol=0, atol=1e-10)
        assert np.isfinite(a["x"]).all()


def test_the_peers_read_the_loop_at_attach(b747_design):
    act, sensors = setting_models(b747_design.plant, "real")
    kf = L.Simulator(b747_design, [KalmanDisturbanceObserver(b747_design)], actuator=act, sensors=sensors).components[0]
    assert kf.noise_used == tuple(np.asarray(sensors.noise_std).tolist())
    assert kf.act.delay == 2 and kf.act.lag == pytest.approx(0.05)
    assert KalmanDisturbanceObserver(b747_design).noise_used == (1e-5, 1e-5)
    given = KalmanDisturbanceObserver(b747_design, measurement_noise=[1e-3, 2e-3])
    assert L.Simulator(b747_design, [given], actuator=act, sensors=sensors).components[0].noise_used == (1e-3, 2e-3)
    eso = L.Simulator(
        b747_design, [ExtendedStateObserver(b747_design, position="modelled")], actuator=act, sensors=sensors
    )
    res = eso.run(L.Uncertainty.from_expressions([(0, 3, "0.02")], ("alpha", "q")), duration=3.0)
    assert np.isfinite(res["f_hat_eso"]).all() and abs(res["f_hat_eso"][-1, 0] - 0.02) < 0.01


def test_bad_values_are_config_errors_naming_the_field(b747_design):
    with pytest.raises(L.ConfigError, match="cutoff.*Nyquist"):
        INDI(b747_design, dt=0.01, cutoff=400.0)
    INDI(b747_design, dt=0.01, cutoff=400.0, filter=False)  # no filter: no cut-off to check
    with pytest.raises(L.ConfigError, match="bandwidth"):
        ExtendedStateObserver(b747_design, bandwidth=-1.0)
    with pytest.raises(L.ConfigError, match="position"):
        ExtendedStateObserver(b747_design, position="guessed")
    with pytest.raises(L.ConfigError, match="measurement_noise"):
        KalmanDisturbanceObserver(b747_design, measurement_noise=[1e-3])
    with pytest.raises(L.ConfigError, match="process_noise"):
        KalmanDisturbanceObserver(b747_design, process_noise=0.0)
    with pytest.raises(L.ConfigError, match="controller.eso"):
        L.load_config(None, {"controller": {"kind": "eso", "eso": {"bandwidth": -1.0}}})
    cfg = L.load_config(None, {"controller": {"kind": "indi", "indi": {"cutoff": 1000.0}}})
    with pytest.raises(L.ConfigError, match="cutoff"):
        L.build(cfg)


def test_simulate_runs_indi_from_the_command_line(tmp_path):
    out = tmp_path / "indi"
    assert (
        main(
            [
                "simulate",
                "--controller",
                "indi",
                "--setting",
                "limits",
                "--duration",
                "2",
                "--no-figures",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert any(out.iterdir())


def test_the_riccati_fallback_solves_what_the_schur_method_gives_up(monkeypatch):
    """The doubling algorithm agrees with scipy where both work, and solves the near-exact integrator
    measurement's equation (wing rock, process_noise 95.9, state_noise 5e-6) where scipy's fails."""
    import scipy.linalg as sla

    from lstmac.controllers import kf_dob

    rng = np.random.default_rng(3)
    a, b = 0.5 * rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    q, r = np.eye(4), np.diag([1.0, 1e-3])
    want = sla.solve_discrete_are(a, b, q, r)
    schur = sla.solve_discrete_are

    def refuse(*args, **kwargs):
        raise np.linalg.LinAlgError("refused")

    monkeypatch.setattr(kf_dob.sla, "solve_discrete_are", refuse)
    assert np.allclose(kf_dob.solve_dare(a, b, q, r), want, rtol=1e-9, atol=1e-12)
    failed = []

    def spy(*args, **kwargs):
        try:
            return schur(*args, **kwargs)
        except (np.linalg.LinAlgError, ValueError):
            failed.append(True)
            raise

    monkeypatch.setattr(kf_dob.sla, "solve_discrete_are", spy)
    nom = Nominal.of(L.ClosedLoopDesign.from_plant("wing-rock"), 0.01)
    gain = kalman_gain(nom, 2, 0.01, 95.8755, 4.94787e-06, np.full(2, kf_dob.MEASUREMENT_FLOOR))
    assert failed == [True]  # the case the fallback is for
    assert gain.shape == (4, 3) and np.all(np.isfinite(gain))
