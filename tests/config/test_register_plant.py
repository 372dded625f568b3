"""lstmac.register_plant: a plant given by its matrices becomes a preset that the studies run on."""

from __future__ import annotations

import pytest

import lstmac
from lstmac._errors import ConfigError
from lstmac.experiments.benchmark import run_benchmark


@pytest.fixture(autouse=True)
def _restore_the_presets():
    """Each test's registrations are taken back: the other tests see the package's presets only."""
    from lstmac.config.schema import REGISTERED_EXPERIMENTS
    from lstmac.core.plant import PLANT_PRESETS

    before, experiments = dict(PLANT_PRESETS), dict(REGISTERED_EXPERIMENTS)
    yield
    PLANT_PRESETS.clear()
    PLANT_PRESETS.update(before)
    REGISTERED_EXPERIMENTS.clear()
    REGISTERED_EXPERIMENTS.update(experiments)


MATRICES = {
    "A_p": [[0.0, 1.0], [-2.0, -0.5]],
    "B_p": [[0.0], [1.0]],
    "C_p": [[1.0], [0.0]],
    "state_names": ["pos", "vel"],
    "limits": {"u_min": -3.0, "u_max": 3.0, "rate_max": 10.0},
}


def test_a_registered_plant_runs_in_the_benchmark(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text(
        "[plant]\nA_p = [[0.0, 1.0], [-2.0, -0.5]]\nB_p = [[0.0], [1.0]]\nC_p = [[1.0], [0.0]]\n"
        'state_names = ["pos", "vel"]\nlimits = { u_min = -3.0, u_max = 3.0, rate_max = 10.0 }\n'
        '[uncertainty]\nsegments = [{ start = 0.0, end = 5.0, expr = "0.5*pos" }]\n'
    )
    plant = lstmac.register_plant("test-registered", f)
    assert plant.name == "test-registered" and lstmac.get_plant("test-registered") is plant
    unc = lstmac.build(lstmac.load_config(f, command="simulate")).uncertainty
    res = run_benchmark(
        plant="test-registered",
        controllers=["baseline", "mrac", "oracle"],
        setting="limits",
        schedules=[unc],
        duration=4.0,
    )
    peaks = {c.kind: c.stat("peak_e_y", 0.5) for c in res.controllers}
    assert res.rate_limit == pytest.approx(10.0) and peaks["oracle"] < peaks["baseline"]


@pytest.mark.parametrize(
    "name, config, words",
    [
        ("b747", {"plant": MATRICES}, "exists"),
        ("", {"plant": MATRICES}, "non-empty"),
        ("no-matrices", {"plant": {"preset": "b747"}}, "must give the matrices"),
        ("bad-shape", {"plant": {**MATRICES, "B_p": [[0.0, 1.0]]}}, "B_p"),
        ("bad-key", {"plant": MATRICES, "colour": 1}, "colour"),
    ],
)
def test_bad_registrations_are_named(name, config, words):
    with pytest.raises((ConfigError, lstmac.PlantError), match=words):
        lstmac.register_plant(name, config)


def test_a_name_registered_twice_needs_replace():
    lstmac.register_plant("test-twice", {"plant": MATRICES})
    with pytest.raises(ConfigError, match="replace=True"):
        lstmac.register_plant("test-twice", {"plant": MATRICES})
    assert lstmac.register_plant("test-twice", {"plant": MATRICES}, replace=True).n_p == 2
