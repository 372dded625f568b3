import numpy as np
import pytest

import lstmac as L


def test_b747_preset_matches_spec():
    p = L.b747()
    assert p.A_p.tolist() == [[-0.32, 0.86], [-0.93, -0.43]]
    assert p.B_p.ravel().tolist() == [-0.02, -1.16]
    assert p.C_p.ravel().tolist() == [0.0, 1.0]
    assert p.state_names == ("alpha", "q") and p.error_names == ("alpha", "q", "xi")
    assert p.error_units == ("rad", "rad/s", "rad")
    assert np.allclose(np.rad2deg(p.limits.u_max), 17.0) and np.allclose(np.rad2deg(p.limits.u_min), -23.0)
    assert np.allclose(np.rad2deg(p.limits.rate_max), 37.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(A_p=[[1.0, 2.0, 3.0]], B_p=[[1.0]], C_p=[[1.0]]), "square"),
        (dict(A_p=np.eye(2), B_p=np.ones((3, 1)), C_p=np.ones((2, 1))), "B_p must have 2 rows"),
        (dict(A_p=np.eye(2), B_p=np.ones((2, 1)), C_p=np.ones((3, 1))), "C_p must have 2 rows"),
        (dict(A_p=[[np.nan, 0], [0, 1]], B_p=[[1.0], [1.0]], C_p=[[1.0], [0.0]]), "non-finite"),
        (dict(A_p=np.ones((2, 2, 2)), B_p=[[1.0], [1.0]], C_p=[[1.0], [0.0]]), "2-D"),
        (dict(A_p=np.diag([-1.0, -2.0]), B_p=[[1.0], [0.0]], C_p=[[1.0], [0.0]]), "not controllable"),
        (dict(A_p=np.eye(2), B_p=[[1.0], [1.0]], C_p=np.eye(2)), "at least as many inputs as outputs"),
        (dict(A_p=[[0.0, 1.0], [0.0, 0.0]], B_p=[[0.0], [1.0]], C_p=[[1.0], [0.0]], state_names=("a", "a")), "unique"),
        (
            dict(A_p=[[0.0, 1.0], [0.0, 0.0]], B_p=[[0.0], [1.0]], C_p=[[1.0], [0.0]], state_names=("t", "v")),
            "reserved",
        ),
    ],
)
def test_plant_validation_errors(kwargs, message):
    with pytest.raises(L.PlantError, match=message):
        L.LinearPlant(**kwargs)


def test_unknown_preset():
    with pytest.raises(L.PlantError, match="unknown plant preset 'f16'"):
        L.get_plant("f16")


def test_from_statespace_transposes_C():
    control = pytest.importorskip("control")
    sys = control.ss([[-0.32, 0.86], [-0.93, -0.43]], [[-0.02], [-1.16]], [[0.0, 1.0]], [[0.0]])
    plant = L.LinearPlant.from_statespace(sys)
    assert plant.C_p.shape == (2, 1) and plant.C_p.ravel().tolist() == [0.0, 1.0]
    design_ss = L.ClosedLoopDesign.from_plant(sys)
    design = L.ClosedLoopDesign.from_plant("b747")
    assert np.allclose(design_ss.K, design.K)
    with pytest.raises(L.PlantError, match="feedthrough"):
        L.LinearPlant.from_statespace(control.ss([[-1.0]], [[1.0]], [[1.0]], [[1.0]]))


def test_matching_gain_remark1():
    plant = L.b747()
    K_u = np.array([[0.3, 0.2]])
    A_u = plant.A_p + plant.B_p @ K_u
    assert np.allclose(L.matching_gain(plant, A_u), K_u)
    with pytest.raises(L.PlantError, match="not matched"):
        L.matching_gain(plant, plant.A_p + np.array([[0.1, 0.0], [0.0, 0.0]]))
