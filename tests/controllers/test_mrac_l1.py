"""Peer controllers (issue 10, first part): MRAC with projection and L1 adaptive control, checked
against hand computations and in a short closed loop."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

import lstmac as L
from lstmac.controllers.l1 import L1Adaptive, adaptation_gain
from lstmac.controllers.mrac import MRAC, projection


def _ctx(x_p, e, t=0.0):
    x = jnp.asarray(np.append(x_p, 0.1))
    zero = jnp.zeros(1)
    return L.Context(
        t=jnp.asarray(t),
        x=x,
        x_m=x - jnp.asarray(e),
        e=jnp.asarray(e),
        x_p=jnp.asarray(x_p),
        r=jnp.asarray([0.1]),
        step=jnp.asarray(0),
        u_bl=zero,
        u_prev=zero,
        rate_flag=zero,
        mag_flag=zero,
        f_true=zero,
    )


def test_mrac_law_matches_a_hand_computation(b747_design):
    mrac = MRAC(b747_design, gamma=3.0, features=["alpha*q", "abs(alpha)*q"], theta_max=100.0)
    x_p, e = np.array([0.2, -0.1]), np.array([0.01, -0.03, 0.02])
    theta = np.random.default_rng(0).normal(size=(5, 1))
    sig, dtheta = mrac.evaluate(jnp.asarray(theta), None, _ctx(x_p, e))
    phi = np.array([0.2, -0.1, 1.0, -0.02, -0.02])
    PB = b747_design.P @ b747_design.B
    assert np.allclose(sig["f_hat_mrac"], theta.T @ phi, rtol=1e-13)
    assert np.allclose(sig["u_mrac"], -theta.T @ phi, rtol=1e-13)
    assert np.allclose(dtheta, 3.0 * np.outer(phi, e @ PB), rtol=1e-13)  # inside the bound: no projection


def test_projection_stops_the_outward_part_on_the_boundary():
    theta_max, eps = 2.0, 0.1
    theta = jnp.asarray([[2.0], [0.0]])  # |theta| = theta_max: g = 1, the boundary
    y = jnp.asarray([[1.0], [1.0]])  # pointing outwards
    p = np.asarray(projection(theta, y, theta_max, eps))
    assert abs(p[0, 0]) < 1e-12 and p[1, 0] == pytest.approx(1.0)  # only the tangential part is left
    inward = -y
    assert np.array_equal(np.asarray(projection(theta, inward, theta_max, eps)), np.asarray(inward))
    inside = jnp.asarray([[1.8], [0.0]])  # below theta_max / sqrt(1 + eps): g < 0
    assert np.array_equal(np.asarray(projection(inside, y, theta_max, eps)), np.asarray(y))


def test_l1_adaptation_gain_matches_the_scalar_formula():
    a, T = 2.0, 0.01
    gain = adaptation_gain(np.array([[-a]]), T)
    phi = (np.exp(-a * T) - 1.0) / (-a)
    assert gain[0, 0] == pytest.approx(-np.exp(-a * T) / phi, rel=1e-12)
    A = np.array([[-1.0, 2.0], [-3.0, -4.0]])
    E = sla.expm(A * T)
    assert np.allclose(adaptation_gain(A, T), -np.linalg.solve(np.linalg.solve(A, E - np.eye(2)), E))


def test_l1_estimates_a_constant_matched_uncertainty(b747_design):
    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 8, "0.05")], ("alpha", "q"))
    l1 = L1Adaptive(b747_design, dt=0.01, omega=20.0)
    res = L.Simulator(b747_design, [l1]).run(unc, duration=8.0)
    late = res.t > 6.0
    assert np.max(np.abs(res["f_hat_l1"][late, 0] - 0.05)) < 1e-3
    assert np.max(np.abs(res["u_l1"][late, 0] + 0.05)) < 1e-3
    assert np.array_equal(res["f_hat"], res["f_hat_l1"])
    assert np.allclose(res["u_cmd"], res["u_bl"] + res["u_l1"], rtol=0, atol=1e-15)


def test_peers_are_registered_and_run_from_a_config(tmp_path):
    assert {"mrac", "l1"} <= set(L.controller_kinds())
    cfg = L.load_config(
        None,
        {
            "controller": {"kind": "mrac", "mrac": {"gamma": 5.0, "features": ["alpha*q"]}},
            "simulation": {"duration": 4.0},
        },
    )
    exp = L.build(cfg)
    assert isinstance(exp.components[0], MRAC) and exp.components[0].n_phi == 4
    res = exp.simulator.run(exp.uncertainty, duration=4.0)
    assert np.isfinite(res["e"]).all() and "rms_u_mrac" in res.metrics()
    with pytest.raises(L.ConfigError, match="controller.l1"):
        L.load_config(None, {"controller": {"kind": "l1", "l1": {"omega": -1.0}}})


def test_gru_compensator_trains_runs_and_loads_by_the_same_recipe(tmp_path, b747_design, short_schedule):
    """(f) the GRU in place of the LSTM: the same trainer, loop and model folders."""
    from lstmac.controllers.networks import GRUNet
    from lstmac.training import TrainHyperparams
    from lstmac.training.trainer import Trainer

    settings = TrainHyperparams.defaults(
        episodes=2,
        ramp_episodes=1,
        duration=4.0,
        hidden_size=6,
        val_random=0,
        val_scales=[0.5],
        offset_samples=20,
        network="gru",
    )
    e_min, e_max = np.array([-0.05, -0.2, -0.08]), np.array([0.07, 0.19, 0.08])
    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 4, "-0.5*exp(x1*x2)")], ("alpha", "q"), name="tiny")
    trainer = Trainer(b747_design, L.AdaptiveNN(b747_design), (e_min, e_max), unc, settings, [0])
    state = trainer.train(progress=False)
    net = trainer.final_params(state)[0]
    assert isinstance(net, GRUNet) and np.isfinite(state.log[-1]["loss"])
    comp = trainer.component(net, 0.7)
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design), comp])
    recs, _ = sim.rollout(short_schedule, duration=4.0, record=("e", "u_gru"))
    off = np.asarray(comp.offline_outputs(net, jnp.asarray(recs["e"])))
    assert np.max(np.abs(0.7 * off - recs["u_gru"])) < 1e-12 and np.max(np.abs(recs["u_gru"])) > 0
    folder = L.save_model(tmp_path / "gru", comp, design=b747_design, dt=0.01, seed=0, normalisation={})
    cfg = L.load_config(
        None, {"controller": {"kind": "ann+gru", "model": str(folder)}, "simulation": {"duration": 4.0}}
    )
    exp = L.build(cfg)
    assert isinstance(exp.components[1].net, GRUNet)
    wrong = L.load_config(None, {"controller": {"kind": "ann+lstm", "model": str(folder)}})
    with pytest.raises(L.ConfigError, match="holds a GRU"):
        L.build(wrong)


def test_concurrent_learning_moves_the_parameters_to_the_true_ones(b747_design):
    """cl-mrac (Chowdhary and Johnson 2010): with f in the regressor's span, the recorded data pull the
    estimate towards the true parameters; the plain MRAC's stay where the tracking error left them."""
    from lstmac.controllers.cl_mrac import ConcurrentLearningMRAC

    unc = L.Uncertainty.from_expressions([(0, 1, "0"), (1, 30, "0.05 + 0.3*alpha - 0.2*q")], ("alpha", "q"))
    ref = L.SquareWave(0.1, 4.0, 1.0)
    true = np.array([0.3, -0.2, 0.05])
    dist = {}
    for comp in (MRAC(b747_design, gamma=10.0), ConcurrentLearningMRAC(b747_design, gamma=10.0, gamma_c=5.0)):
        res = L.Simulator(b747_design, [comp], reference=ref).run(unc, duration=30.0)
        dist[comp.kind] = float(np.linalg.norm(res["theta_mrac"][-1] - true))
    assert dist["cl-mrac"] < 0.5 * dist["mrac"]  # measured 0.16 against 0.36
    # the model error it records from two measured states matches the true f
    cl = ConcurrentLearningMRAC(b747_design)
    x0, x1 = jnp.asarray([0.01, 0.02, 0.0]), jnp.asarray([0.0102, 0.0199, -0.0002])
    _, f = cl.model_error(x0, x1, jnp.asarray([0.0]), jnp.asarray([0.0]))
    xdot = (np.asarray(x1) - np.asarray(x0)) / 0.01
    mid = 0.5 * (np.asarray(x0) + np.asarray(x1))
    assert np.allclose(f, np.linalg.pinv(b747_design.B) @ (xdot - b747_design.A @ mid), rtol=1e-12)


def test_singular_value_selection_keeps_a_richer_stack_and_the_rank_check_waits_for_full_rank(b747_design):
    """cl-mrac's stack by the singular-value-maximising selection (Chowdhary and Johnson 2011): once full, a
    point replaces the one whose replacement raises the stack's least singular value, so that value never
    falls, and it ends above the FIFO stack's; with the rank check the recorded term waits for full rank."""
    from lstmac.controllers.cl_mrac import ConcurrentLearningMRAC

    unc = L.Uncertainty.from_expressions([(0, 1, "0"), (1, 30, "0.05 + 0.3*alpha - 0.2*q")], ("alpha", "q"))
    ref = L.SquareWave(0.1, 4.0, 1.0)
    kw = dict(gamma=10.0, gamma_c=5.0, stack_size=8)
    sigma = {}
    for sel in ("fifo", "svd"):
        comp = ConcurrentLearningMRAC(b747_design, selection=sel, rank_check=sel == "fifo", **kw)
        res = L.Simulator(b747_design, [comp], reference=ref).run(unc, duration=20.0)
        sigma[sel] = np.asarray(res["sigma_min_clmrac"])
    full = 8 * 10 + 1  # the stack is full after 8 recorded points
    assert np.all(np.diff(sigma["svd"][full + 10 :]) >= -1e-12)  # the least singular value never falls
    assert sigma["svd"][-1] > sigma["fifo"][-1]
    # the rank check: until the stack spans the regressor, the law is the plain MRAC's
    plain = L.Simulator(b747_design, [MRAC(b747_design, gamma=10.0)], reference=ref).run(unc, duration=0.3)
    checked = L.Simulator(b747_design, [ConcurrentLearningMRAC(b747_design, rank_check=True, **kw)], reference=ref).run(
        unc, duration=0.3
    )
    assert np.array_equal(plain["theta_mrac"], checked["theta_mrac"])
    with pytest.raises(L.ConfigError, match="selection"):
        ConcurrentLearningMRAC(b747_design, selection="lifo")


def test_l1_fed_the_applied_input_agrees_without_limits_and_does_not_wind_up_under_them(b747_design):
    """predictor_input = "applied" feeds B (u_prev - u_bl): without limits it estimates f as the commanded
    variant does (to O(dt)); with the input held at a tight limit, the commanded variant's predictor takes
    the clipped part of u_l1 for uncertainty and its estimate winds up, the applied variant's stays on f."""
    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 8, "0.05")], ("alpha", "q"))
    clip = L.SaturatingActuator(u_min=[-0.03], u_max=[0.03], rate_max=[10.0])
    runs = {}
    for kind in ("commanded", "applied"):
        l1 = L1Adaptive(b747_design, dt=0.01, omega=20.0, predictor_input=kind)
        runs[kind] = L.Simulator(b747_design, [l1]).run(unc, duration=8.0)
        runs[kind, "limits"] = L.Simulator(b747_design, [l1], actuator=clip).run(unc, duration=8.0)
    late = runs["applied"].t > 6.0
    free_c, free_a = runs["commanded"]["f_hat_l1"][late, 0], runs["applied"]["f_hat_l1"][late, 0]
    assert np.max(np.abs(free_a - 0.05)) < 2e-3 and np.max(np.abs(free_a - free_c)) < 1e-3
    lim_c, lim_a = runs["commanded", "limits"], runs["applied", "limits"]
    assert np.all(np.abs(lim_a["u"][late, 0]) >= 0.03 - 1e-12)  # held at the limit
    assert np.max(np.abs(lim_a["f_hat_l1"][late, 0] - 0.05)) < 2e-3  # still estimates f
    assert np.max(np.abs(lim_c["f_hat_l1"][late, 0])) > 1.0  # winds up
    with pytest.raises(L.ConfigError, match="predictor_input"):
        L1Adaptive(b747_design, predictor_input="measured")
