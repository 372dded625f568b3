"""The wing-rock benchmark: plant preset, uncertainty schedules, experiment presets (docs/wing_rock.md)."""

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

import lstmac as L
import lstmac.training.runs as pipeline
from lstmac.cli import main
from lstmac.config import Config, build, experiment_defaults, load_config
from lstmac.core.uncertainty import (
    WING_ROCK_TEST,
    WING_ROCK_TEST_COEFFICIENTS,
    WING_ROCK_TRAIN,
    WING_ROCK_TRAIN_COEFFICIENTS,
    wing_rock_expression,
)

EXPERIMENTS = Path(L.__file__).parent / "config" / "presets"
PRESET = EXPERIMENTS / "wing_rock.toml"
TRAIN_PRESET = EXPERIMENTS / "train_wing_rock.toml"
W_STAR = (0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214)


def test_plant_preset_matrices_names_and_limits():
    p = L.get_plant("wing-rock")
    assert p.name == "wing-rock" and p.A_p.tolist() == [[0.0, 1.0], [0.0, 0.0]]
    assert p.B_p.ravel().tolist() == [0.0, 3.0] and p.C_p.ravel().tolist() == [1.0, 0.0]
    assert p.state_names == ("phi", "p") and p.state_units == ("rad", "rad/s")
    assert p.input_names == ("aileron",) and p.input_units == ("rad",) and p.output_names == ("phi",)
    assert p.error_names == ("phi", "p", "xi") and p.error_units == ("rad", "rad/s", "rad*s")
    lim = p.limits
    assert lim.u_min.tolist() == [-0.8] and lim.u_max.tolist() == [0.8] and lim.rate_max.tolist() == [4.0]
    assert L.get_plant("b747").name == "b747"  # the paper's preset is untouched
    # the documented design of the preset: LQR Q = diag(10, 1, 10), R = 1
    d = build(load_config(PRESET, base=experiment_defaults("simulate"))).design
    assert np.allclose(d.K, [[4.7908, 2.0479, -3.1623]], atol=1e-4)
    assert np.allclose(sorted(d.eig_A_m.real), [-2.5456, -2.5456, -1.0524], atol=1e-4)


def test_f_is_delta_over_l_delta_at_a_hand_computed_state():
    unc = L.get_uncertainty("wing-rock-test")  # the plant's own names by default
    phi, p = 0.3, -0.7
    delta = 0.8 + 0.2314 * 0.3 + 0.6918 * (-0.7) - 0.6245 * 0.3 * (-0.7) + 0.0095 * 0.7 * (-0.7) + 0.0214 * 0.3**3
    assert float(unc(np.array([phi, p]), 5.0)[0]) == pytest.approx(delta / 3.0, rel=1e-12)  # the nominal W* at 5 s
    # matched and in input units: B_p f puts exactly Delta into the roll acceleration
    plant = L.get_plant("wing-rock")
    assert np.allclose(plant.B_p @ np.asarray(unc(np.array([phi, p]), 5.0)), [0.0, delta])
    # the expression names the plant's states; x1, x2 are not needed
    assert WING_ROCK_TEST[1][2] == (
        "(0.8 + 0.2314*phi + 0.6918*p - 0.6245*abs(phi)*p + 0.0095*abs(p)*p + 0.0214*phi^3)/3"
    )
    assert float(unc(np.array([phi, p]), 1.0)[0]) == 0.0  # no uncertainty before the first switch
    # the nonlinear-only segment of the test (13-17 s): 3 x (W3 |phi| p + W4 |p| p + W5 phi^3) / 3
    nl = 3 * (-0.6245 * 0.3 * (-0.7) + 0.0095 * 0.7 * (-0.7) + 0.0214 * 0.3**3) / 3
    assert float(unc(np.array([phi, p]), 15.0)[0]) == pytest.approx(nl, rel=1e-12)


@pytest.mark.parametrize(
    "name, table, coeffs, end",
    [
        ("wing-rock-train", WING_ROCK_TRAIN, WING_ROCK_TRAIN_COEFFICIENTS, 60.0),
        ("wing-rock-test", WING_ROCK_TEST, WING_ROCK_TEST_COEFFICIENTS, 110.0),
    ],
)
def test_schedules_are_contiguous_and_written_from_their_coefficients(name, table, coeffs, end):
    unc = L.get_uncertainty(name, ("phi", "p"), scale=2.0)
    assert unc.name == name and unc.scale == 2.0 and unc.segments[0].start == 0.0 and unc.segments[-1].end == end
    for a, b in zip(unc.segments, unc.segments[1:]):
        assert a.end == b.start
    assert [(a, b, e) for a, b, e in table] == [(a, b, wing_rock_expression(w)) for a, b, w in coeffs]
    assert [s.label for s in unc.segments] == [e for _, _, e in table]
    assert any(w == W_STAR for _, _, w in coeffs) or name == "wing-rock-train"
    assert any(w[:3] == (0.0, 0.0, 0.0) and any(w[3:]) for _, _, w in coeffs)  # a nonlinear-only segment
    assert any(all(c < 0 for c in np.sign(w) * np.sign(W_STAR)) for _, _, w in coeffs)  # a sign-changed W*


def test_train_and_test_schedules_differ():
    train, test = L.get_uncertainty("wing-rock-train"), L.get_uncertainty("wing-rock-test")
    assert set(train.switch_times).isdisjoint(test.switch_times)
    sets = lambda c: {w for _, _, w in c if any(w)}  # noqa: E731  (the zero segments aside)
    assert sets(WING_ROCK_TRAIN_COEFFICIENTS).isdisjoint(sets(WING_ROCK_TEST_COEFFICIENTS))
    # no switch coincides with a transition of the preset's square wave (1, 11, 21, ... s)
    transitions = {1.0 + 10.0 * k for k in range(11)}
    assert transitions.isdisjoint(set(train.switch_times) | set(test.switch_times))


def test_presets_refuse_a_plant_without_phi_and_p():
    for name in ("wing-rock-train", "wing-rock-test"):
        with pytest.raises(L.ConfigError, match=f"the {name} preset needs a plant with states named phi and p"):
            L.get_uncertainty(name, ("alpha", "q"))
    with pytest.raises(L.ConfigError, match="missing phi"):
        L.get_uncertainty("wing-rock-test", ("x", "p"))
    with pytest.raises(L.ConfigError, match="1 input"):
        L.get_uncertainty("wing-rock-test", ("phi", "p"), m=2)
    with pytest.raises(L.ConfigError, match="states named phi and p"):
        build(
            load_config(overrides={"uncertainty": {"preset": "wing-rock-test"}}, base=experiment_defaults("simulate"))
        )  # the b747 plant
    assert {"wing-rock-test", "wing-rock-train"} <= set(L.core.uncertainty.UNCERTAINTY_PRESETS)


def _leaves(d, prefix=()):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _leaves(v, prefix + (k,))
        else:
            yield prefix + (k,), v


@pytest.mark.parametrize("path", [PRESET, TRAIN_PRESET])
def test_experiment_presets_hold_only_what_differs_from_the_defaults(path):
    defaults = Config().model_dump(mode="json")
    for keys, value in _leaves(tomllib.loads(path.read_text())):
        node = defaults
        for k in keys:
            node = node[k]
        assert node != value, f"{path.name}: {'.'.join(keys)} = {value!r} is the default"


def test_baseline_and_ann_finite_over_110_s_and_the_ann_reduces_the_error():
    cfg = load_config(PRESET, {"simulation": {"dt": 0.02}}, base=experiment_defaults("simulate"))
    runs = {}
    for kind in ("baseline", "ann"):
        exp = build(cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"kind": kind})}))
        assert exp.duration == 110.0 and exp.uncertainty.name == "wing-rock-test" and exp.plant.name == "wing-rock"
        res = exp.run()
        e = np.asarray(res["e"])
        assert e.shape[0] == 5501 and np.all(np.isfinite(e)) and np.all(np.isfinite(np.asarray(res["x"])))
        runs[kind] = res.metrics()
    bl, ann = runs["baseline"], runs["ann"]
    for key in ("rms_e_phi", "peak_e_phi", "rms_e_p"):
        assert ann[key] < bl[key], key
    assert ann["unsettled_switches_e_phi"] <= bl["unsettled_switches_e_phi"]
    # the desired response is sensible: the roll angle follows the +-0.5 rad square wave
    assert bl["peak_e_phi"] < 0.5 and ann["peak_e_phi"] < 0.5


def test_ann_finite_under_the_preset_limits_and_they_bind():
    cfg = load_config(
        PRESET, {"simulation": {"dt": 0.02}, "actuator": {"saturation": True}}, base=experiment_defaults("simulate")
    )
    res = build(cfg).run()
    met = res.metrics()
    assert np.all(np.isfinite(np.asarray(res["e"]))) and met["frac_mag_sat"] > 0
    u = np.asarray(res["u"])
    assert np.abs(u).max() <= 0.8 + 1e-12


def test_cli_simulate_with_the_preset(tmp_path, capsys):
    out = tmp_path / "wr"
    # the full 110 s at dt = 0.02 s: the loop compiled by the test above is reused
    assert main(["simulate", "--config", str(PRESET), "--dt", "0.02", "--no-figures", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "wing-rock / ann / wing-rock-test" in text and "e_phi" in text
    met = json.loads((out / "metrics.json").read_text())
    assert math.isfinite(met["rms_e_phi"]) and [s["t"] for s in met["switches"]] == list(
        L.get_uncertainty("wing-rock-test").switch_times
    )
    resolved = tomllib.loads((out / "config.toml").read_text())
    assert resolved["plant"]["preset"] == "wing-rock" and resolved["reference"]["kind"] == "square"


def test_train_preset_chooses_the_wing_rock_training_schedule(monkeypatch, tmp_path):
    cfg = load_config(TRAIN_PRESET, base=experiment_defaults("train"))
    assert cfg.train.uncertainty == "wing-rock-train" and cfg.plant.preset == "wing-rock"
    seen = []

    class Stop(Exception):
        pass

    def spy(name, state_names=None, **kw):
        seen.append((name, tuple(state_names)))
        raise Stop

    # run_training builds its schedule from [train] uncertainty (lstmac/pipeline.py), not a fixed paper-train
    monkeypatch.setattr(pipeline, "get_uncertainty", spy)
    with pytest.raises(Stop):
        pipeline.run_training(cfg, tmp_path / "t", progress=False)
    assert seen == [("wing-rock-train", ("phi", "p"))]
