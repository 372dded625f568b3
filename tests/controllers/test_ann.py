"""The ANN update laws and the robustifying term against a hand computation (SPEC section 1)."""

import math

import jax.numpy as jnp  # noqa: E402
import numpy as np
import pytest

import lstmac as L
from lstmac.controllers import Context


def hand_ann(W, V, x_p, e, PB, F, G, kappa, k_z, Z_M):
    xb = np.append(x_p, 1.0)
    z = V.T @ xb
    sig = 1.0 / (1.0 + np.exp(-z))
    sb = np.append(sig, 1.0)
    n_h = len(z)
    Sp = np.vstack([np.diag(sig * (1 - sig)), np.zeros((1, n_h))])  # (n_h+1) x n_h, last row zero
    ePB = (e @ PB).reshape(1, -1)  # e^T P B
    ne = np.linalg.norm(e)
    dW = F @ (np.outer(sb - Sp @ V.T @ xb, ePB) - kappa * ne * W)
    dV = G @ (xb.reshape(-1, 1) @ ePB @ W.T @ Sp - kappa * ne * V)
    f_hat = W.T @ sb
    bpe = PB.T @ e
    Zhat = math.sqrt(np.sum(W**2) + np.sum(V**2))
    v = -(bpe / np.linalg.norm(bpe)) * k_z * ne * (Zhat + Z_M) if np.linalg.norm(bpe) > 0 else np.zeros_like(bpe)
    return f_hat, dW, dV, v


def _ctx(x_p, e):
    import jax.numpy as jnp

    x = jnp.asarray(np.append(x_p, 0.2))
    zero = jnp.zeros(1)
    return Context(
        t=jnp.asarray(0.0),
        x=x,
        x_m=x - jnp.asarray(e),
        e=jnp.asarray(e),
        x_p=jnp.asarray(x_p),
        r=zero,
        step=jnp.asarray(0),
        u_bl=zero,
        u_prev=zero,
        rate_flag=zero,
        mag_flag=zero,
        f_true=zero,
    )


@pytest.mark.parametrize("kappa, k_z, matrix_gains", [(0.0, 0.0, False), (0.7, 0.3, False), (1.0, 0.5, True)])
def test_update_law_matches_hand_computation(b747_design, kappa, k_z, matrix_gains):
    rng = np.random.default_rng(0)
    n_h = 3
    F = np.diag([10.0, 8.0, 6.0, 4.0]) if matrix_gains else 10.0 * np.eye(n_h + 1)
    G = np.array([[5.0, 1.0, 0.0], [1.0, 4.0, 0.5], [0.0, 0.5, 3.0]]) if matrix_gains else 10.0 * np.eye(3)
    ann = L.AdaptiveNN(
        b747_design,
        n_hidden=n_h,
        F=F if matrix_gains else 10.0,
        G=G if matrix_gains else 10.0,
        kappa=kappa,
        k_z=k_z,
        W_M=2.0,
        V_M=3.0,
    )
    W = rng.normal(size=(n_h + 1, 1))
    V = rng.normal(size=(3, n_h))
    x_p = np.array([0.2, -0.1])
    e = np.array([0.01, -0.03, 0.02])
    sig, (dW, dV) = ann.evaluate((jnp.asarray(W), jnp.asarray(V)), None, _ctx(x_p, e))
    PB = b747_design.P @ b747_design.B
    f_hat, dW_h, dV_h, v_h = hand_ann(W, V, x_p, e, PB, F, G, kappa, k_z, math.sqrt(13.0))
    assert np.allclose(sig["f_hat_ann"], f_hat, rtol=1e-13) and np.allclose(sig["u_ad"], -f_hat, rtol=1e-13)
    assert np.allclose(dW, dW_h, rtol=1e-12, atol=1e-15)
    assert np.allclose(dV, dV_h, rtol=1e-12, atol=1e-15)
    assert np.allclose(sig["v"], v_h, rtol=1e-12, atol=1e-15)
    if k_z > 0:
        # the robustifying term opposes B^T P e, so e^T P B v <= 0 (it removes energy)
        assert float(e @ PB @ np.asarray(sig["v"])) < 0


def test_robustifying_term_is_zero_where_BtPe_is_zero():
    term = L.RobustifyingTerm(np.array([[1.0], [0.0], [0.0]]), k_z=1.0, W_M=1.0, V_M=1.0)
    W, V = jnp.ones((5, 1)), jnp.ones((3, 4))
    assert float(term(jnp.asarray([0.0, 0.3, 0.1]), W, V)[0]) == 0.0  # B^T P e = 0 exactly, |e| > 0
    v = float(term(jnp.asarray([0.1, 0.3, 0.1]), W, V)[0])
    assert v == pytest.approx(-1.0 * math.sqrt(0.11) * (math.sqrt(17.0) + math.sqrt(2.0)), rel=1e-12)


def test_tanh_option_and_paper_initialisation(b747_design):
    import jax

    ann = L.AdaptiveNN(b747_design)
    (W0, V0), _ = ann.init(jax.random.PRNGKey(0))
    assert W0.shape == (5, 1) and np.all(np.asarray(W0) == 0)
    assert V0.shape == (3, 4) and 0 <= float(V0.min()) and float(V0.max()) <= 1
    t = L.AdaptiveNN(b747_design, activation="tanh")
    V = jnp.asarray(np.full((3, 4), 0.3))
    W = jnp.ones((5, 1))
    xb = np.array([0.1, 0.2, 1.0])
    expected = np.tanh(V.T @ xb).sum() + 1.0
    assert float(t.estimate(W, V, jnp.asarray([0.1, 0.2]))[0]) == pytest.approx(float(expected), rel=1e-13)
    with pytest.raises(L.ConfigError, match="activation: Input should be 'sigmoid' or 'tanh'"):
        L.AdaptiveNN(b747_design, activation="relu")
    with pytest.raises(L.ConfigError, match="positive"):
        L.AdaptiveNN(b747_design, F=-1.0)


def _weight_norm(result):
    """|Z_hat|_F = sqrt(|W|_F^2 + |V|_F^2) at every step of a run."""
    W, V = np.asarray(result["ann_W"]), np.asarray(result["ann_V"])
    return np.sqrt(np.sum(W**2, axis=-1) + np.sum(V**2, axis=-1))


def test_kappa_and_kz_paths_in_closed_loop(b747_design, short_schedule):
    def run(**kw):
        ann = L.AdaptiveNN(b747_design, record_weights=True, **kw)
        return L.Simulator(b747_design, [ann]).run(short_schedule, duration=8.0)

    plain, emod, robust = run(), run(kappa=1.0), run(kappa=1.0, k_z=0.05)
    assert np.all(np.isfinite(robust["e"]))
    assert np.max(np.abs(robust["v"])) > 0 and np.max(np.abs(plain["v"])) == 0
    assert not np.allclose(robust["e"], plain["e"])
    # e-modification (kappa > 0, no robustifying term) keeps the weights smaller.  Same V(0)
    # (same seed); measured over the 8 s: mean |Z_hat|_F 0.46 x and final 0.11 x the kappa = 0 run
    n0, n1 = _weight_norm(plain), _weight_norm(emod)
    assert n1[0] == n0[0]
    assert n1.mean() < 0.6 * n0.mean()
    assert n1[-1] < 0.2 * n0[-1]
