"""Theorem-1 bound formulas against a hand computation on a small system."""

import math

import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.paper.stability import StabilityConstants, analyse, reference_bound


@pytest.fixture(scope="module")
def small_design():
    # a first-order plant with integral action: x' = -x + u, y = x
    return L.ClosedLoopDesign.from_plant(L.LinearPlant(A_p=[[-1.0]], B_p=[[1.0]], C_p=[[1.0]]))


def test_bounds_match_hand_computation(small_design):
    d = small_design
    c = StabilityConstants(eps_N=0.1, W_M=1.0, V_M=2.0, b_x=50.0, C_m=0.3)
    kappa, k_z, n_h = 0.5, 2.0, 3
    rep = analyse(d, kappa=kappa, k_z=k_z, activation="tanh", n_hidden=n_h, constants=c, u_lstm_bound=0.7)
    BtP = np.linalg.norm(d.B.T @ d.P)
    lam = np.linalg.eigvalsh(d.Q).min()
    Z_M = math.sqrt(1 + 4)
    C_sig, C_sigp = math.sqrt(n_h + 1), 1.0  # tanh
    C0 = 2 * C_sig * Z_M + 0.1
    C1 = 2 * C_sigp * 0.3 * Z_M
    C2 = 2 * C_sigp * Z_M
    q0 = BtP * (C0 + 0.7)
    q1 = C1 * BtP / kappa + Z_M
    e_bound = (kappa * q1**2 + 4 * q0) / (2 * lam)
    z_bound = q1 / 2 + math.sqrt(q1**2 / 4 + q0 / kappa)
    assert rep.C0 == pytest.approx(C0) and rep.C1 == pytest.approx(C1) and rep.C2 == pytest.approx(C2)
    assert rep.q0 == pytest.approx(q0) and rep.q1 == pytest.approx(q1)
    assert rep.e_bound == pytest.approx(e_bound) and rep.z_bound == pytest.approx(z_bound)
    assert rep.lambda_min_Q_required == pytest.approx((kappa * q1**2 + 4 * q0) / (2 * (50.0 - 0.3)))
    assert rep.lambda_min_Q_required_paper == pytest.approx((kappa * q1**2 + 4 * q0) / (2 * (50.0 + 0.3)))
    # k_z = 2 is not > C_2 = 2 sqrt(5): violated, and said so
    assert not rep.assumptions_hold and any("k_z" in v for v in rep.violated)
    ok = analyse(
        d,
        kappa=kappa,
        k_z=1.01 * C2,
        activation="tanh",
        n_hidden=n_h,
        constants=StabilityConstants(eps_N=0.1, W_M=1.0, V_M=2.0, b_x=1e4, C_m=0.3),
        u_lstm_bound=0.7,
    )
    assert ok.assumptions_hold and ok.violated == []


def test_paper_settings_are_outside_the_theorem(b747_design):
    rep = analyse(b747_design, kappa=0.0, k_z=0.0)
    assert not rep.assumptions_hold
    assert rep.q1 is None and rep.e_bound is None
    assert any("kappa = 0" in v for v in rep.violated) and any("k_z = 0" in v for v in rep.violated)


def test_reference_bound_holds_on_the_step(b747_design):
    b = reference_bound(b747_design, np.array([0.1]))
    sim = L.Simulator(b747_design, [])
    recs, _ = sim.rollout(L.Uncertainty.none(), duration=60.0, record=("x_m",))
    peak = np.linalg.norm(recs["x_m"], axis=1).max()
    assert peak <= b["guaranteed"] + 1e-9 and b["step"] == pytest.approx(peak, rel=1e-3)


def test_cli_stability_json(tmp_path, capsys):
    assert main(["stability", "--out", str(tmp_path)]) == 0
    text = capsys.readouterr().out
    assert "OUTSIDE the theorem's assumptions" in text
    import json

    data = json.loads((tmp_path / "stability.json").read_text())
    for key in (
        "lambda_min_Q",
        "C0",
        "C1",
        "C2",
        "q0",
        "q1",
        "e_bound",
        "z_bound",
        "u_lstm_bound",
        "assumptions_hold",
        "violated",
    ):
        assert key in data
    assert data["u_lstm_bound"] is None and data["assumptions_hold"] is False
    cfg = tmp_path / "ok.toml"
    cfg.write_text("[controller.ann]\nkappa = 1.0\nk_z = 15.0\n[stability]\nb_x = 10000.0\n")
    assert main(["stability", "--config", str(cfg), "--out", str(tmp_path / "ok")]) == 0
    ok = json.loads((tmp_path / "ok" / "stability.json").read_text())
    assert ok["assumptions_hold"] is True and ok["e_bound"] > 0


def test_fit_ideal_weights_padding_rows_do_not_count():
    """The fit pads its samples to a power of two with rows of weight 0: more padding gives the same fit."""
    from lstmac.paper.stability import _fit_kernel, fit_ideal_weights

    rng = np.random.default_rng(0)
    x = rng.normal(size=(37, 2))
    f = (np.tanh(x @ np.array([0.7, -0.4])) + 0.1 * x[:, 0])[:, None]
    V0 = rng.uniform(size=(3, 4))
    W, V, resid = fit_ideal_weights(x, f, n_hidden=4, init_V=V0, steps=50)
    assert resid < np.std(f)  # it fits something
    # the same samples padded to 128 rows instead of 64
    X = np.zeros((128, 3))
    X[:37, :2], X[:37, 2] = x, 1.0
    F = np.zeros((128, 1))
    F[:37] = f
    w = np.zeros(128)
    w[:37] = 1.0
    W2, V2, resid2 = _fit_kernel("sigmoid", 50)(V0, X, F, w, 1e-4)
    np.testing.assert_allclose(np.asarray(W2), W, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(np.asarray(V2), V, rtol=1e-8, atol=1e-10)
    assert float(resid2) == pytest.approx(resid, rel=1e-8)
