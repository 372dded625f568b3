"""The Lyapunov-based LSTM peer (kind ``lb-lstm``): its law against finite differences, the
projection's bound, the sampling of the recurrence, the factories and a short closed loop."""

from __future__ import annotations

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.controllers.lb_lstm import LbLSTMConfig, LyapunovLSTM
from lstmac.controllers.registry import build_component, config_for


def _ctx(x_p, e, step=0):
    x = jnp.asarray(np.append(x_p, 0.1))
    zero = jnp.zeros(1)
    return L.Context(
        t=jnp.asarray(0.0),
        x=x,
        x_m=x - jnp.asarray(e),
        e=jnp.asarray(e),
        x_p=jnp.asarray(x_p),
        r=jnp.asarray([0.1]),
        step=jnp.asarray(step),
        u_bl=zero,
        u_prev=zero,
        rate_flag=zero,
        mag_flag=zero,
        f_true=zero,
    )


def _weights(comp, seed):
    """Initial weights with a random (non-zero) read-out, so that every block of the Jacobian is non-zero."""
    theta, _ = comp.init(jax.random.PRNGKey(seed))
    net = comp.unflatten(theta)
    rng = np.random.default_rng(seed)
    head_w = jnp.asarray(rng.normal(size=net.head.weight.shape))
    return comp.flatten(eqx.tree_at(lambda n: (n.head.weight, n.head.bias), net, (head_w, jnp.asarray([0.3]))))


@pytest.mark.parametrize("gate_gain", [1.0, 0.5])
def test_update_is_gamma_jacobian_transpose_of_BtPe_by_finite_differences(b747_design, gate_gain):
    comp = LyapunovLSTM(b747_design, hidden_size=3, gamma=2.0, gate_gain=gate_gain, theta_max=1e3, input_scale=3.0)
    theta = _weights(comp, 0)
    rng = np.random.default_rng(1)
    h, c = jnp.asarray(rng.normal(size=3) * 0.5), jnp.asarray(rng.normal(size=3) * 0.5)
    x_p, e = np.array([0.2, -0.1]), np.array([0.01, -0.03, 0.02])
    sig, dtheta = eqx.filter_jit(comp.evaluate)(theta, (h, c, jnp.zeros(2)), _ctx(x_p, e, step=5))
    out = jax.jit(lambda th: comp.output(th, jnp.asarray(x_p), (h, c))[0][0])
    th0 = np.asarray(theta)
    step = 1e-6
    J = np.empty(th0.size)
    for j in range(th0.size):  # central differences, weight by weight
        d = np.zeros_like(th0)
        d[j] = step
        J[j] = (float(out(th0 + d)) - float(out(th0 - d))) / (2 * step)
    BtPe = float(e @ (b747_design.P @ b747_design.B)[:, 0])
    n_cell = comp.n_theta - 3 - 1  # the read-out (1 x 3 and its bias) comes last
    gain = np.full(th0.size, 2.0)
    gain[:n_cell] *= gate_gain
    assert np.allclose(np.asarray(dtheta), gain * J * BtPe, rtol=1e-6, atol=1e-12)
    assert np.count_nonzero(J[:n_cell]) > 0.9 * n_cell  # the cell weights take part
    assert np.allclose(sig["f_hat_lblstm"], out(theta), rtol=1e-14) and np.array_equal(
        sig["u_lblstm"], -sig["f_hat_lblstm"]
    )
    jac = eqx.filter_jit(comp.jacobian)(theta, jnp.asarray(x_p), (h, c))
    assert np.allclose(np.asarray(jac)[0], J, rtol=1e-6, atol=1e-10)
    # the read-out part is the ANN's outer-layer law W' = F h e^T P B (SPEC section 1)
    h_new = np.asarray(comp.output(theta, jnp.asarray(x_p), (h, c))[1][0])
    assert np.allclose(np.asarray(dtheta)[n_cell:], 2.0 * np.append(h_new, 1.0) * BtPe, rtol=1e-12)


def test_projection_keeps_theta_bounded_under_a_large_error(b747_design):
    x_p, e = jnp.asarray([0.3, 0.2]), jnp.asarray([2.0, -3.0, 1.0])  # a huge, constant error
    state = (jnp.full(4, 0.2), jnp.full(4, -0.1), jnp.zeros(2))

    def norms(theta_max):
        comp = LyapunovLSTM(b747_design, hidden_size=4, gamma=20.0, theta_max=theta_max)  # |theta'(0)| ~ 100
        theta0 = _weights(comp, 2)

        def body(th, _):  # RK4 on theta' at the frozen error
            f = lambda t: comp.evaluate(t, state, _ctx(x_p, e))[1]
            k1 = f(th)
            k2 = f(th + 0.005 * k1)
            k3 = f(th + 0.005 * k2)
            k4 = f(th + 0.01 * k3)
            th = th + 0.01 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return th, jnp.linalg.norm(th)

        return np.asarray(jax.lax.scan(body, theta0, None, length=500)[1])

    bounded = norms(10.0)
    assert bounded.max() <= 10.0 * (1 + 1e-3) and bounded.max() > 9.5  # it reaches the bound, not beyond
    assert norms(1e6).max() > 100.0  # without it theta runs away


def test_recurrent_state_is_sampled_once_per_step(b747_design):
    """With frozen weights, f_hat at t_k is the LSTM's output over the samples x_p(t_0..t_k)."""
    comp = LyapunovLSTM(b747_design, hidden_size=5, input_scale=4.0)
    theta = _weights(comp, 3)
    xs = np.random.default_rng(4).normal(size=(12, 2)) * 0.2

    @eqx.filter_jit
    def step(disc, ctx):
        disc = comp.sample(theta, disc, ctx)
        return disc, comp.evaluate(theta, disc, ctx)[0]["f_hat_lblstm"]

    disc = comp.init(jax.random.PRNGKey(0))[1]
    got = []
    for k, x in enumerate(xs):
        disc, f_hat = step(disc, _ctx(x, np.zeros(3), step=k))
        got.append(np.asarray(f_hat))
    want = np.asarray(comp.unflatten(theta).sequence(jnp.asarray(4.0 * xs)))
    assert np.allclose(np.array(got), want, rtol=1e-12, atol=1e-14)


def test_builds_from_settings_and_a_toml_config(tmp_path, b747_design):
    s = config_for("lb-lstm")
    assert isinstance(s, LbLSTMConfig) and s == LbLSTMConfig()
    build = L.controllers.BuildContext(design=b747_design, dt=0.01)
    comp = build_component("lb-lstm", {"hidden_size": 4, "gamma": 20.0}, build)
    assert isinstance(comp, LyapunovLSTM) and comp.hidden_size == 4 and comp.n_theta == 4 * 4 * (2 + 4 + 1) + 4 + 1
    theta0, (h0, c0, _) = comp.init(jax.random.PRNGKey(0))
    assert theta0.shape == (comp.n_theta,) and not np.any(h0) and not np.any(c0)
    assert float(comp.unflatten(theta0).step(jnp.ones(2), (h0, c0))[0][0]) == 0.0  # f_hat(0) = 0
    cfg = tmp_path / "lb.toml"
    cfg.write_text(
        '[controller]\nkind = "lb-lstm"\n\n[controller.lb-lstm]\nhidden_size = 4\ngamma = 20.0\n'
        "input_scale = [10.0, 30.0]\n\n[simulation]\nduration = 2.0\n\n"
        '[[uncertainty.segments]]\nstart = 0.0\nend = 1.0\nexpr = "0"\n\n'
        '[[uncertainty.segments]]\nstart = 1.0\nend = 2.0\nexpr = "0.05 + 0.5*x1*x2"\n'
    )
    exp = L.build(L.load_config(cfg))
    (c,) = exp.components
    assert isinstance(c, LyapunovLSTM) and c.hidden_size == 4 and np.allclose(c.input_scale, [10.0, 30.0])
    out = tmp_path / "run"  # and through the command line
    assert main(["simulate", "--config", str(cfg), "--controller", "lb-lstm", "--no-figures", "--out", str(out)]) == 0
    met = json.loads((out / "metrics.json").read_text())
    assert met["rms_u_lblstm"] > 0 and "rms_u_lblstm_deg" in met
    assert "hidden_size = 4" in (out / "config.toml").read_text()
    with pytest.raises(L.ConfigError, match="controller.lb-lstm"):
        L.load_config(None, {"controller": {"kind": "lb-lstm", "lb-lstm": {"gama": 1.0}}})
    with pytest.raises(L.ConfigError, match="theta_max"):
        LyapunovLSTM(b747_design, theta_max=1.0)


@pytest.mark.slow  # the default tier's slowest; the end-to-end tier runs it
def test_reduces_the_tracking_error_of_the_baseline_on_paper_test(b747_design):
    unc = L.get_uncertainty("paper-test")
    base = L.Simulator(b747_design, []).run(unc, duration=20.0)
    res = L.Simulator(b747_design, [LyapunovLSTM(b747_design)]).run(unc, duration=20.0)
    rms = lambda r, i: float(np.sqrt(np.mean(r["e"][:, i] ** 2)))
    for i in (0, 1):  # alpha and q
        assert rms(res, i) < 0.7 * rms(base, i)
    assert np.max(np.abs(res["e"][:, 1])) < np.max(np.abs(base["e"][:, 1]))
    assert np.allclose(res["f_hat"], res["f_hat_lblstm"]) and np.allclose(
        res["u_cmd"], res["u_bl"] + res["u_lblstm"], rtol=0, atol=1e-15
    )
    assert res["theta_norm_lblstm"].max() <= LbLSTMConfig().theta_max
