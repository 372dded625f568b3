"""Deep MRAC (Joshi and Chowdhary, CDC 2019): the outer layer's MRAC law on hand-computed features,
the model error its buffer records, the inner-layer training, the factories, and the loop on
paper-test against the LQR alone."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L
from lstmac.controllers.deep_mrac import DeepMRAC, DeepMRACConfig
from lstmac.controllers.registry import config_for
from lstmac.core.uncertainty import PAPER_TEST


def _ctx(x, e, *, step=0, u_prev=0.0, r=0.0, t=0.0):
    x = jnp.asarray(x)
    zero = jnp.zeros(1)
    return L.Context(
        t=jnp.asarray(t),
        x=x,
        x_m=x - jnp.asarray(e),
        e=jnp.asarray(e),
        x_p=x[:2],
        r=jnp.asarray([r]),
        step=jnp.asarray(step),
        u_bl=zero,
        u_prev=jnp.asarray([u_prev]),
        rate_flag=zero,
        mag_flag=zero,
        f_true=zero,
    )


def test_outer_layer_follows_the_mrac_law_on_hand_computed_features(b747_design):
    dm = DeepMRAC(b747_design, hidden=[3, 2], gamma=4.0, input_scale=2.0, theta_max=100.0, sgd_steps=0)
    W, disc = dm.init(jax.random.PRNGKey(0))
    assert W.shape == (3, 1) and not np.any(W)  # n_phi = 2 + 1, W(0) = 0
    rng = np.random.default_rng(1)
    params = tuple(
        (jnp.asarray(rng.normal(size=A.shape)), jnp.asarray(rng.normal(size=b.shape))) for A, b in disc[3][0]
    )  # non-zero biases too
    disc = (*disc[:3], (params, *disc[3][1:]), disc[4])
    W = jnp.asarray(rng.normal(size=(3, 1)))
    x, e = np.array([0.2, -0.1, 0.05]), np.array([0.01, -0.03, 0.02])
    sig, dW = dm.evaluate(W, disc, _ctx(x, e))
    (A1, b1), (A2, b2) = [(np.asarray(A), np.asarray(b)) for A, b in params]
    phi = np.append(np.tanh(A2 @ np.tanh(A1 @ (2.0 * x[:2]) + b1) + b2), 1.0)
    PB = b747_design.P @ b747_design.B
    assert np.allclose(sig["f_hat_dmrac"], np.asarray(W).T @ phi, rtol=1e-13)
    assert np.allclose(sig["u_dmrac"], -np.asarray(W).T @ phi, rtol=1e-13)
    assert np.allclose(dW, 4.0 * np.outer(phi, e @ PB), rtol=1e-13)  # inside the bound: no projection
    # frozen inner layers: sample() records data but never changes them
    new = dm.sample(W, disc, _ctx(x, e, step=10))
    for (A, b), (A0, b0) in zip(new[3][0], params):
        assert np.array_equal(A, A0) and np.array_equal(b, b0)


def test_buffer_records_the_true_model_error_and_training_reduces_its_loss(b747_design):
    """In the closed loop with an ideal actuator and a known f, the recorded targets are f at the
    midpoint states; the inner-layer update lowers the buffer loss with W fixed as the last layer."""
    expr = "0.05 + 0.5*alpha*q - 0.3*q"
    unc = L.Uncertainty.from_expressions([(0, 3, expr)], ("alpha", "q"))
    dm = DeepMRAC(b747_design, record_every=1, buffer_size=400, sgd_steps=0)
    res = L.Simulator(b747_design, [dm], reference=L.SquareWave(0.1, 1.0, 0.2)).run(unc, duration=3.0)
    x, u, r = res["x"], res["u"], res["r"]
    assert np.max(np.abs(res["u_cmd"] - res["u_bl"] - res["u_dmrac"])) < 1e-15
    assert np.array_equal(res["f_hat"], res["f_hat_dmrac"])
    # replay the loop's measurements through sample(): step k sees x_k, the input applied at k-1, r_k
    sample = eqx.filter_jit(dm.sample)
    W, disc = dm.init(jax.random.PRNGKey(0))
    for k in range(len(res.t)):
        disc = sample(W, disc, _ctx(x[k], np.zeros(3), step=k, u_prev=u[k - 1, 0] if k else 0.0, r=r[k, 0]))
    xs, ys, count = disc[2]
    n = len(res.t) - 1
    assert int(count) == n
    mid = 0.5 * (x[:-1, :2] + x[1:, :2])
    f_mid = 0.05 + 0.5 * mid[:, 0] * mid[:, 1] - 0.3 * mid[:, 1]
    assert np.allclose(xs[:n], mid, rtol=0, atol=1e-15)
    # the helper holds the step's first input: its target is f plus half the input's change over the
    # step (the input is -K x + u_dmrac, not constant), up to O(dt^2)
    half_du = 0.5 * (u[1:, 0] - u[:-1, 0])
    assert np.max(np.abs(ys[:n, 0] - (f_mid + half_du))) < 1e-5 < 1e-2 * np.max(np.abs(f_mid))
    assert np.max(np.abs(half_du)) < 0.03 * np.max(np.abs(f_mid))

    # the slow time scale: Adam on the buffer, W held as the network's last layer
    trained = DeepMRAC(b747_design, record_every=1, buffer_size=400, sgd_steps=50, learning_rate=1e-2)
    W = jnp.asarray(np.random.default_rng(2).normal(size=(trained.n_phi, 1)))
    _, disc0 = trained.init(jax.random.PRNGKey(0))
    params, opt_state, _ = disc0[3]
    before = float(trained.buffer_loss(params, W, xs, ys, jnp.ones(len(xs)) * (jnp.arange(len(xs)) < n)))
    new_params, _, last = eqx.filter_jit(trained.train)(params, opt_state, W, xs, ys, count, jax.random.PRNGKey(1))
    after = float(trained.buffer_loss(new_params, W, xs, ys, jnp.ones(len(xs)) * (jnp.arange(len(xs)) < n)))
    assert after < 0.5 * before and float(last) < before
    # the same update through sample() at a due step, and with a random minibatch
    ctx = _ctx(x[-1], np.zeros(3), step=trained.update_every, u_prev=u[-2, 0], r=r[-1, 0])
    disc_full = (*disc0[:2], (xs, ys, count), disc0[3], disc0[4])
    out = trained.sample(W, disc_full, ctx)
    assert float(trained.buffer_loss(out[3][0], W, xs, ys, (jnp.arange(len(xs)) < n) * 1.0)) < before
    mini = DeepMRAC(b747_design, buffer_size=400, sgd_steps=50, learning_rate=1e-2, batch_size=32)
    p_mini, _, _ = mini.train(params, mini._tx().init(params), W, xs, ys, count, jax.random.PRNGKey(3))
    assert float(mini.buffer_loss(p_mini, W, xs, ys, (jnp.arange(len(xs)) < n) * 1.0)) < before


def test_builds_from_a_config_and_from_its_settings(tmp_path):
    assert "deep-mrac" in L.controller_kinds()
    assert config_for("deep-mrac") == DeepMRACConfig()
    toml = tmp_path / "dmrac.toml"
    toml.write_text(
        '[controller]\nkind = "deep-mrac"\n\n[controller.deep-mrac]\nhidden = [8, 4]\ngamma = 5.0\n'
        'targets = "generative"\n\n[simulation]\nduration = 2.0\n'
    )
    exp = L.build(L.load_config(toml))
    dm = exp.components[0]
    assert isinstance(dm, DeepMRAC) and dm.hidden == (8, 4) and dm.n_phi == 5 and float(dm.gamma) == 5.0
    assert dm.targets == "generative" and dm.dt == 0.01
    for bad in ({"hidden": [0]}, {"gamma": -1.0}, {"learning_rate": float("nan")}, {"typo": 1}):
        with pytest.raises(L.ConfigError, match="controller.deep-mrac"):
            L.load_config(None, {"controller": {"kind": "deep-mrac", "deep-mrac": bad}})
    with pytest.raises(L.ConfigError, match="deep-mrac"):
        DeepMRAC(L.ClosedLoopDesign.from_plant("b747"), buffer_size=0)


def test_reduces_the_tracking_error_of_the_lqr_alone_on_paper_test(b747_design):
    """paper-test x 1 over 0-20 s (its first four segments, which are the whole schedule there)."""
    unc = L.Uncertainty.from_expressions(PAPER_TEST[:4], ("alpha", "q"), name="paper-test 0-20 s")
    base = L.Simulator(b747_design, []).run(unc, duration=20.0).metrics()
    res = L.Simulator(b747_design, [DeepMRAC(b747_design)]).run(unc, duration=20.0)
    dm = res.metrics()
    assert np.isfinite(res["e"]).all() and "rms_u_dmrac" in dm
    assert dm["rms_e_q"] < 0.6 * base["rms_e_q"]  # measured 0.40 against 1.00 deg/s
    assert dm["rms_e_alpha"] < 0.3 * base["rms_e_alpha"]  # 0.20 against 1.65 deg
    assert dm["peak_e_q"] < base["peak_e_q"]  # 1.45 against 2.39 deg/s
    assert np.all(np.isfinite(res["dmrac_loss"])) and np.max(res["dmrac_loss"]) > 0  # the inner layers trained
