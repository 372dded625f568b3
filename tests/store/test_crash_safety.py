"""Crash safety: training killed with SIGKILL at chosen moments, then resumed, ends bit-identical
to an uninterrupted run; a checkpoint write that fails part-way leaves the previous one loadable;
the same seed and config give identical metrics.json in two processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import lstmac as L
from lstmac.store.model import load_checkpoint, save_checkpoint

TINY = """seed = 0
[train]
episodes = 6
ramp_episodes = 2
duration = 4.0
hidden_size = 8
val_every = 2
val_scales = [0.5]
val_random = 0
checkpoint_every = 2
normalisation_runs = 4
offset_samples = 20
"""


def _train(cfg: Path, out: Path, *, fault: str | None = None, resume: bool = False) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "LSTMAC_FAULT"}
    if fault:
        env["LSTMAC_FAULT"] = fault
    cmd = [sys.executable, "-m", "lstmac.cli", "train", "--config", str(cfg), "--quiet", "--out", str(out)]
    return subprocess.run(cmd + (["--resume"] if resume else []), capture_output=True, text=True, env=env, timeout=300)


def _weights_sha(out: Path) -> str:
    return json.loads((out / "model" / "model.json").read_text())["weights_sha256"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    cfg = root / "tiny.toml"
    cfg.write_text(TINY)
    straight = _train(cfg, root / "straight")
    assert straight.returncode == 0, straight.stderr
    return cfg, root, _weights_sha(root / "straight")


@pytest.mark.slow
def test_killed_at_every_moment_then_resumed_is_bit_identical(tiny):
    """One training folder killed five times: from outside while it computes (an episode's rollout),
    then at each injected moment; every restart resumes the last checkpoint, and the end is
    bit-identical to the uninterrupted run."""
    cfg, root, reference = tiny
    out = root / "killed"
    env = {k: v for k, v in os.environ.items() if k != "LSTMAC_FAULT"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "lstmac.cli", "train", "--config", str(cfg), "--quiet", "--out", str(out)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.time() + 240
    while not (out / "checkpoint" / "state.json").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)  # from outside, while the next episodes compute
    proc.wait()
    episodes = [json.loads((out / "checkpoint" / "state.json").read_text())["episode"]]
    for fault in ("episode:2", "update:1", "checkpoint-write:1", "checkpoint-commit:1"):
        killed = _train(cfg, out, fault=fault, resume=True)
        assert killed.returncode == -signal.SIGKILL, (fault, killed.stderr)
        assert not (out / "model" / "model.json").exists()
        episodes.append(json.loads((out / "checkpoint" / "state.json").read_text())["episode"])
    assert episodes == sorted(episodes) and episodes[-1] < 6  # each kill lost at most its own work
    resumed = _train(cfg, out, resume=True)
    assert resumed.returncode == 0, resumed.stderr
    assert _weights_sha(out) == reference
    assert not list((out / "checkpoint").glob(".*.tmp"))  # no debris of the killed writes


def test_failed_checkpoint_write_leaves_the_previous_one(tmp_path, monkeypatch, b747_design):
    from lstmac.store import io as lio
    from lstmac.training import TrainHyperparams
    from lstmac.training.trainer import Trainer

    unc = L.Uncertainty.from_expressions([(0, 2, "0"), (2, 4, "-0.5*exp(x1*x2)")], ("alpha", "q"), name="tiny")
    settings = TrainHyperparams.defaults(
        episodes=2, ramp_episodes=1, duration=4.0, hidden_size=4, val_random=0, val_scales=[0.5], offset_samples=20
    )
    trainer = Trainer(
        b747_design,
        L.AdaptiveNN(b747_design),
        (np.array([-0.05, -0.2, -0.08]), np.array([0.07, 0.19, 0.08])),
        unc,
        settings,
        [0],
    )
    state = trainer.train(progress=False, stop_after=1)
    save_checkpoint(tmp_path, state, fingerprint={"x": 1})
    first = (tmp_path / "state.json").read_bytes()
    trainer.train(state, progress=False, stop_after=1)
    real = lio.atomic_write
    calls = {"n": 0}

    def failing(path, writer, mode="w"):
        calls["n"] += 1
        if Path(path).name == "state.json":
            raise OSError(28, "No space left on device")
        return real(path, writer, mode)

    import lstmac.store.model as model_mod

    monkeypatch.setattr(model_mod, "atomic_write", failing)
    monkeypatch.setattr(lio, "atomic_write", failing)
    with pytest.raises(OSError):
        save_checkpoint(tmp_path, state, fingerprint={"x": 1})
    monkeypatch.undo()
    assert (tmp_path / "state.json").read_bytes() == first
    again = load_checkpoint(tmp_path, trainer.init_state(), fingerprint={"x": 1})
    assert again.episode == 1


@pytest.mark.slow
def test_same_seed_same_metrics_in_two_processes(tmp_path):
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        res = subprocess.run(
            [
                sys.executable,
                "-m",
                "lstmac.cli",
                "simulate",
                "--duration",
                "12",
                "--seed",
                "4",
                "--no-figures",
                "--out",
                str(out),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert res.returncode == 0, res.stderr
        outs.append((out / "metrics.json").read_bytes())
    assert outs[0] == outs[1] and len(outs[0]) > 1000
