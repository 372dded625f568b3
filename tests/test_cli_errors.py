"""Hostile input to the command line, configs, training folders and the Python API (issue 9):
one line, a non-zero exit, a message that names the problem; nothing written on a refusal."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.training.runs import run_training


def _err(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err, err  # one line
    return err


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--seed", str(2**64)], "seed"),
        (["--seed", "-1"], "seed"),
        (["--dt", "1e-7"], "would record"),
        (["--scale", "nan"], "scale"),
        (["--duration", "0.005", "--dt", "0.01"], "whole number of steps"),
    ],
)
def test_cli_refuses_bad_flags_in_one_line(tmp_path, capsys, args, fragment):
    assert main(["simulate", *args, "--no-figures", "--out", str(tmp_path / "o")]) == 2
    assert fragment in _err(capsys)


@pytest.mark.parametrize(
    "toml, fragment",
    [
        ("[reference]\nt_start = nan\n", "reference.t_start"),
        ("[controller.ann]\nV0_low = nan\n", "V0_low"),
        ("[controller.ann]\nn_hidden = 100000000\n", "n_hidden"),
        ("[train]\nhidden_size = 100000\n", "hidden_size"),
        ("[metrics]\nwindows = [[10.0, 5.0]]\n", "run forwards"),
        ("[metrics]\nwindows = [[500.0, 600.0]]\n", "outside the run"),
        ("seed = 1.5\n", "seed"),
        ('[controller]\nkind = "ann+ann"\n', "twice"),
        ("[controller.nope]\nx = 1\n", "unknown table [controller.nope]"),
        ('[reference]\nkind = "custom"\nexpr = "1/(t - 150)"\n[simulation]\nduration = 200.0\n', "command r(t)"),
    ],
)
def test_cli_refuses_bad_configs_in_one_line(tmp_path, capsys, toml, fragment):
    cfg = tmp_path / "c.toml"
    cfg.write_text(toml)
    assert main(["simulate", "--config", str(cfg), "--no-figures", "--out", str(tmp_path / "o")]) == 2
    assert fragment in _err(capsys)


def test_out_is_checked_before_any_work(tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["simulate", "--out", str(afile)]) == 2
    assert "is a file, not a folder" in _err(capsys)
    assert main(["train", "--out", "/proc/lstmac-cannot-write/x"]) == 2
    assert "cannot write" in _err(capsys)
    assert main(["bench", "--only", "nope", "--out", str(tmp_path / "b.json")]) == 2
    assert "unknown benchmark" in _err(capsys)


def test_stale_figures_of_an_earlier_run_are_removed(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["simulate", "--duration", "4", "--out", str(out)]) == 0
    assert (out / "errors.png").exists()
    (out / "mine.txt").write_text("a user's own file")
    assert main(["simulate", "--duration", "4", "--no-figures", "--out", str(out)]) == 0
    assert not (out / "errors.png").exists() and (out / "mine.txt").exists()
    assert set(json.loads((out / "outputs.json").read_text())["files"]) == {
        "metrics.json",
        "trajectory.csv",
        "run.json",
        "config.toml",
    }


def test_internal_errors_are_one_line_and_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    import lstmac.commands as cli_mod

    def broken(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(cli_mod, "build", broken)
    assert main(["simulate", "--out", str(tmp_path / "o")]) == 1
    err = _err(capsys)
    assert "internal error: RuntimeError: boom" in err and "--debug" in err
    assert main(["simulate", "--debug", "--out", str(tmp_path / "o")]) == 1
    assert "Traceback" in capsys.readouterr().err


def test_python_api_misuse_is_named(b747_design, short_schedule):
    other = L.ClosedLoopDesign.from_plant("b747", R_lqr=np.array([[3.0]]))
    with pytest.raises(L.ConfigError, match="another design"):
        L.Simulator(b747_design, [L.AdaptiveNN(other)])
    sim = L.Simulator(b747_design, [L.AdaptiveNN(b747_design)])
    with pytest.raises(L.ConfigError, match="seed must be an integer"):
        sim.run(short_schedule, duration=2.0, seed=1.5)
    with pytest.raises(L.ConfigError, match="ClosedLoopDesign"):
        L.Simulator("b747")
    with pytest.raises(L.ConfigError, match="ClosedLoopDesign"):
        L.AdaptiveNN("b747")
    with pytest.raises(L.ConfigError, match="dt must be a number"):
        L.Simulator(b747_design, dt="0.01")
    with pytest.raises(L.ConfigError, match="duration must be a number"):
        sim.run(short_schedule, duration="2")
    with pytest.raises(L.ConfigError, match="Uncertainty"):
        sim.run("paper-test", duration=2.0)
    with pytest.raises(L.ConfigError, match="x_p0"):
        sim.rollout(short_schedule, duration=2.0, x_p0=[1.0, float("nan")])
    with pytest.raises(L.ConfigError, match="would record"):
        sim.rollout([short_schedule] * 100000, duration=8.0, seeds=[0])
    with pytest.raises(L.ConfigError, match="recurrent weights"):
        L.LSTMNet(3, 100000, 1, key=jax.random.PRNGKey(0))
    res = sim.run(short_schedule, duration=2.0)
    with pytest.raises(L.ConfigError, match="outside the run"):
        res.metrics([(5.0, 6.0)])


TINY = {
    "train": {
        "episodes": 2,
        "ramp_episodes": 1,
        "duration": 4.0,
        "hidden_size": 4,
        "val_every": 1,
        "val_scales": [0.5],
        "val_random": 0,
        "checkpoint_every": 100,
        "normalisation_runs": 3,
        "offset_samples": 20,
    }
}


@pytest.mark.slow  # about 50 s: the end-to-end tier keeps the default tier under 8 minutes
def test_training_folders_refuse_clearly_and_write_nothing(tmp_path, b747_design):
    cfg = L.load_config(None, TINY)
    # a bad --init-model is found before the normalisation runs
    bad = cfg.model_copy(update={"train": cfg.train.model_copy(update={"init_model": str(tmp_path / "none")})})
    with pytest.raises(L.CheckpointError, match="does not exist"):
        run_training(bad, tmp_path / "a", progress=False)
    assert not (tmp_path / "a" / "normalisation.json").exists()
    # a crash before the first checkpoint leaves a normalisation: another setting recomputes it
    run_training(cfg, tmp_path / "b", progress=False, stop_after=1)
    (tmp_path / "b" / "checkpoint" / "state.json").unlink()
    other = L.load_config(None, {"train": {**TINY["train"], "normalisation_runs": 5}})
    run_training(other, tmp_path / "b", progress=False)
    stored = json.loads((tmp_path / "b" / "normalisation.json").read_text())
    assert stored["runs"] == 5 and stored["settings"]["runs"] == 5
    # a model folder whose config.toml is edited or deleted does not load
    model = tmp_path / "b" / "model"
    L.load_model(model, design=b747_design)
    text = (model / "config.toml").read_text()
    (model / "config.toml").write_text(text + "\n# edited\n")
    with pytest.raises(L.CheckpointError, match="edited"):
        L.load_model(model)
    (model / "config.toml").unlink()
    with pytest.raises(L.CheckpointError, match="config.toml is missing"):
        L.load_model(model)


@pytest.mark.parametrize(
    "text, words",
    [
        ("[train]\nbase_gradient = 0\n", "train.base_gradient: must be true or false, not a number (0)"),
        (
            "[train]\nnormalisation_runs = 1000000000\n",
            "train.normalisation_runs: Input should be less than or equal to 100000",
        ),
    ],
)
def test_a_switch_given_a_number_and_a_huge_workload_are_refused_naming_the_key(tmp_path, capsys, text, words):
    from lstmac.cli import main

    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert main(["train", "--config", str(cfg), "--out", str(tmp_path / "out")]) == 2
    assert words in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_bare_dotted_sweep_key_and_an_empty_evaluation_list_are_named(tmp_path):
    from lstmac._errors import ConfigError
    from lstmac.experiments.sweep import load_sweep

    bare = tmp_path / "bare.toml"
    bare.write_text('controller = "ann+lstm"\n[axes]\ntrain.lr = [0.001]\n')
    with pytest.raises(ConfigError, match=r'quote a dotted key, "train.lr" = \.\.\.'):
        load_sweep(bare)
    empty = tmp_path / "empty.toml"
    empty.write_text('controller = "cl-mrac"\nevaluate = []\n[axes]\n"controller.cl-mrac.gamma" = [1.0]\n')
    with pytest.raises(ConfigError, match="evaluate: List should have at least 1 item"):
        load_sweep(empty)
