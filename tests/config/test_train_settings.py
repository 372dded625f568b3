"""Training where the compensator is benchmarked: `lstmac train --setting real`, per-seed warm starts."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.config.schema import experiment_defaults, load_config
from lstmac.experiments.tuned import read_tuned
from lstmac.training.runs import experiment_for_training, init_model_dirs


def test_the_real_presets_ann_gains_are_those_ann_lstm_runs_with_in_the_real_setting():
    tuned, _ = read_tuned(None)
    ann = tuned["b747"]["real"]["ann+lstm"]["ann"]
    preset = experiment_defaults("train_real")["controller"]["ann"]
    assert (preset["F"], preset["G"]) == (ann["F"], ann["G"])


def test_train_setting_real_trains_with_lag_delay_noise_and_the_real_ann():
    cfg = load_config(None, {}, command="train_real")
    exp = experiment_for_training(cfg)
    assert cfg.train.rate_info and exp.actuator.lag > 0
    sensors = exp.simulator.sensors
    assert sensors is not None and sensors.delay > 0 and sensors.noise_std is not None
    assert np.allclose(exp.components[0].F, experiment_defaults("train_real")["controller"]["ann"]["F"])


@pytest.fixture(scope="module")
def seed_folder(tmp_path_factory, b747_design):
    root = tmp_path_factory.mktemp("init")
    for s in (0, 1):
        net = L.LSTMNet(3, 4, 1, key=jax.random.PRNGKey(10 + s))
        comp = L.Compensator(net, [-0.05, -0.2, -0.08], [0.07, 0.19, 0.08], offset_samples=20)
        L.save_model(
            root / f"seed-{s}" / "model",
            comp,
            design=b747_design,
            dt=0.01,
            seed=s,
            normalisation={
                "e_min": [-0.05, -0.2, -0.08],
                "e_max": [0.07, 0.19, 0.08],
                "runs": 1,
                "seed": 0,
                "uncertainty": "paper-train",
            },
        )
    return root


def test_a_multi_seed_init_folder_warm_starts_each_seed_from_its_own(seed_folder):
    assert init_model_dirs(seed_folder, [1, 0]) == [seed_folder / "seed-1" / "model", seed_folder / "seed-0" / "model"]
    one = seed_folder / "seed-0" / "model"
    assert init_model_dirs(one, [0, 5]) == [one, one]
    with pytest.raises(L.CheckpointError, match="none for seed"):
        init_model_dirs(seed_folder, [3])


@pytest.mark.slow  # whole commands, interrupts and resumes: the end-to-end tier
def test_train_real_from_a_seed_folder_keeps_the_warm_starts_normalisation(tmp_path, seed_folder, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "[train]\nepisodes = 1\nramp_episodes = 0\nduration = 2.0\nhidden_size = 4\nval_every = 1\n"
        "val_scales = [0.08]\nval_random = 0\n"
    )
    rc = main(
        [
            "train",
            "--setting",
            "real",
            "--init-model",
            str(seed_folder),
            "--seed",
            "1",
            "--config",
            str(cfg),
            "--quiet",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    assert rc == 0, capsys.readouterr().err
    model = L.load_model(tmp_path / "o")
    assert model.meta["normalisation"]["e_min"] == [-0.05, -0.2, -0.08]
    saved = load_config(tmp_path / "o" / "config.toml")
    assert saved.setting == "real" and saved.train.rate_info
    assert main(["train", "--setting", "ideal", "--saturation", "--out", str(tmp_path / "p")]) == 2
    assert "contradicts --setting ideal" in capsys.readouterr().err
    # wing rock has its own real-setting preset (train_wing_rock_real.toml): its plant, the setting, rate-informed
    from lstmac.config.schema import plant_experiment

    wr = load_config(None, {}, base=plant_experiment("wing-rock", "train_real"))
    assert wr.plant.preset == "wing-rock" and wr.setting == "real" and wr.train.rate_info
    assert wr.train.uncertainty == "wing-rock-train" and list(wr.train.scales) == [0.2, 0.5]
