import numpy as np
import pytest

import lstmac as L


def test_b747_lqr_gain_and_reference_model(b747_design):
    d = b747_design
    assert np.allclose(d.K, [[0.308, -1.175, 1.0]], atol=1e-3)
    eig = np.sort_complex(d.eig_A_m)
    expected = np.sort_complex(np.array([-0.192, -0.957 + 0.958j, -0.957 - 0.958j]))
    assert np.allclose(eig, expected, atol=1e-3)
    # augmentation convention of SPEC section 1
    assert np.allclose(d.B_m.ravel(), [0, 0, 1]) and np.allclose(d.A[2], [0, -1, 0])
    # Lyapunov equation and positive definiteness
    assert np.allclose(d.A_m.T @ d.P + d.P @ d.A_m, -np.eye(3), atol=1e-12)
    assert np.linalg.eigvalsh(d.P).min() > 0


def test_non_hurwitz_A_m_is_refused():
    with pytest.raises(L.DesignError, match="not Hurwitz"):
        L.ClosedLoopDesign.from_plant("b747", K=np.zeros((1, 3)))


def test_bad_weights_and_shapes():
    with pytest.raises(L.DesignError, match="R_lqr must be positive definite"):
        L.ClosedLoopDesign.from_plant("b747", R_lqr=0.0)
    with pytest.raises(L.DesignError, match="Q_lqr must be"):
        L.ClosedLoopDesign.from_plant("b747", Q_lqr=np.ones((2, 2)))
    with pytest.raises(L.DesignError, match="K must have shape"):
        L.ClosedLoopDesign.from_plant("b747", K=np.zeros((2, 3)))


def test_zero_at_origin_blocks_integral_action():
    # G(s) = 1/(s+1) - 2/(s+2) = -s / ((s+1)(s+2)): a zero at s = 0, so x_e' = r - y cannot be stabilised
    plant = L.LinearPlant(A_p=np.diag([-1.0, -2.0]), B_p=[[1.0], [1.0]], C_p=[[1.0], [-2.0]])
    with pytest.raises(L.PlantError, match="transmission zero at s = 0"):
        L.ClosedLoopDesign.from_plant(plant)


def test_bandwidth_is_positive_and_below_fastest_pole(b747_design):
    bw = b747_design.bandwidth_hz()
    assert 0 < bw < np.abs(b747_design.eig_A_m).max() / (2 * np.pi)
