"""A MIMO plant (3 states, 2 inputs, 2 outputs) with a Python-callable uncertainty."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla

import lstmac as L


@pytest.fixture(scope="module")
def mimo():
    plant = L.LinearPlant(
        A_p=[[-0.5, 1.0, 0.0], [-1.0, -0.4, 0.3], [0.0, 0.2, -1.5]],
        B_p=[[0.0, 0.0], [1.0, 0.2], [0.1, 1.0]],
        C_p=[[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]],
        state_names=("a", "b", "c"),
        output_names=("ya", "yc"),
        input_names=("u1", "u2"),
    )
    return L.ClosedLoopDesign.from_plant(plant)


def test_mimo_baseline_is_exact_and_ann_helps(mimo):
    d = mimo
    assert d.K.shape == (2, 5) and d.B_m.shape == (5, 2) and np.max(np.linalg.eigvals(d.A_m).real) < 0
    ref = L.Step([0.1, -0.05], 1.0, s=2)
    recs, _ = L.Simulator(d, [], reference=ref).rollout(L.Uncertainty.none(m=2), duration=10.0, record=("x",))
    n = 5
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = d.A_m
    M[:n, n] = d.B_m @ np.array([0.1, -0.05])
    E = sla.expm(M * 0.01)
    x = np.zeros(n)
    exact = []
    for k in range(1001):
        exact.append(x)
        x = E[:n, :n] @ x + (E[:n, n] if (k + 0.5) * 0.01 >= 1.0 else 0.0)
    assert np.max(np.abs(recs["x"] - np.array(exact))) < 1e-8

    def f(x_p, t):  # a Python callable: one value per input
        return jnp.stack([0.5 * jnp.sin(3 * x_p[0]) + 0.2, -0.3 * x_p[1] * x_p[2] + 0.1])

    unc = L.Uncertainty([L.Segment(0.0, 2.0, lambda x_p, t: jnp.zeros(2)), L.Segment(2.0, 30.0, f, "callable")], m=2)
    base = L.Simulator(d, [], reference=ref).run(unc, duration=30.0).metrics()
    ann = L.Simulator(d, [L.AdaptiveNN(d, n_hidden=6)], reference=ref).run(unc, duration=30.0)
    m = ann.metrics()
    assert ann["u_ad"].shape == (3001, 2) and ann["f_hat"].shape == (3001, 2)
    assert m["rms_e_a"] < base["rms_e_a"] and m["rms_e_c"] < base["rms_e_c"]
    assert {"peak_e_ya", "peak_e_yc"} <= set(m["switches"][0]) and "rms_u_ad_u1" in m
    with pytest.raises(L.ConfigError, match="2 input"):
        L.Simulator(d, []).rollout(L.Uncertainty.none(m=1), duration=1.0)


def test_cli_saturation_flag(tmp_path):
    import json

    from lstmac.cli import main

    assert (
        main(
            [
                "simulate",
                "--saturation",
                "--uncertainty",
                "paper-train",
                "--scale",
                "0.2",
                "--duration",
                "12",
                "--no-figures",
                "--out",
                str(tmp_path),
            ]
        )
        == 0
    )
    met = json.loads((tmp_path / "metrics.json").read_text())
    assert met["frac_rate_sat"] > 0 and met["frac_mag_sat"] > 0
    assert met["peak_rate_u_deg"] <= 37.0 + 1e-6
