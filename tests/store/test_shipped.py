"""The learned controllers that ship with the package: ``lstmac models``, ``--model NAME``."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pytest

import lstmac as L
from lstmac.cli import main
from lstmac.controllers.compensator import Compensator
from lstmac.controllers.lstm import LSTMNet
from lstmac.experiments.benchmark import parse_model_specs, shipped_rows
from lstmac.store.model import save_model
from lstmac.store.shipped import ROOT_VARIABLE, shipped_models

INDEX = """
[b747-limits]
kind = "lstm"
plant = "b747"
setting = "limits"
row = "lstm (warm, residual+error)"
command = "lstmac compare campaigns/x.toml --out runs/x"
models = ["b747-limits/seed-0", "b747-limits/seed-1"]
"""


@pytest.fixture
def shipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, b747_design) -> Path:
    root = tmp_path / "shipped"
    for seed in (0, 1):
        net = LSTMNet(4, 4, 1, key=jax.random.PRNGKey(seed))
        comp = Compensator(net, -np.ones(4), np.ones(4), inputs=("residual", "error"), design=b747_design, dt=0.01)
        save_model(
            root / "b747-limits" / f"seed-{seed}", comp, design=b747_design, dt=0.01, seed=seed, normalisation={}
        )
    (root / "index.toml").write_text(INDEX)
    monkeypatch.setenv(ROOT_VARIABLE, str(root))
    return root


def test_models_lists_every_shipped_controller_as_text_and_json(shipped: Path, capsys) -> None:
    assert main(["models", "--json"]) == 0
    (entry,) = json.loads(capsys.readouterr().out)
    assert {k: entry[k] for k in ("name", "kind", "plant", "setting")} == {
        "name": "b747-limits",
        "kind": "lstm",
        "plant": "b747",
        "setting": "limits",
    }
    assert entry["seeds"] == 2 and len(entry["fingerprint"]) == 64
    assert main(["models"]) == 0
    assert "b747-limits: lstm on b747, limits setting, 2 seed(s)" in capsys.readouterr().out
    # the fingerprint follows the weights
    (shipped / "b747-limits" / "seed-1" / "model.json").write_text(
        (shipped / "b747-limits" / "seed-0" / "model.json").read_text()
    )
    assert shipped_models()[0].fingerprint != entry["fingerprint"]


def test_a_shipped_name_runs_in_simulate_and_benchmark(shipped: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "sim"
    assert main(["simulate", "--model", "b747-limits", "--duration", "2", "--no-figures", "--out", str(out)]) == 0
    cfg = (out / "config.toml").read_text()
    assert str(shipped / "b747-limits" / "seed-0") in cfg and 'setting = "limits"' in cfg
    assert parse_model_specs(["b747-limits"]) == {
        "limits:lstm": [str(shipped / "b747-limits" / f"seed-{s}") for s in (0, 1)]
    }
    assert shipped_rows(["b747-limits", "gru=somewhere"]) == ["lstm"]
    capsys.readouterr()
    assert main(["simulate", "--model", "b747-limits", "--controller", "ann+lstm", "--out", str(tmp_path / "x")]) != 0
    assert "does not fit it" in capsys.readouterr().err


def test_a_benchmark_plans_a_shipped_model_that_reads_the_residual(shipped: Path) -> None:
    """The benchmark's plan loads each model of a shipped row with the plant's design and step (a model that
    reads the residual was refused there as 'load it with its design and step')."""
    from lstmac.experiments.benchmark import plan_benchmark

    models = parse_model_specs(["b747-limits"])
    plan = plan_benchmark(plant="b747", settings=["limits"], controllers=["lstm"], models=models, n=1)
    assert [len(d) for d in plan.model_digests.values()] == [2] and all(
        len(x) == 64 for x in plan.model_digests["limits:lstm"]
    )


def test_an_unknown_name_is_refused_naming_the_shipped_ones(shipped: Path) -> None:
    with pytest.raises(L.ConfigError, match="b747-limits; lstmac models lists them"):
        parse_model_specs(["b747-real"])


def test_the_package_index_is_valid(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv(ROOT_VARIABLE, raising=False)
    for model in shipped_models():
        assert model.kind and model.plant and model.setting and model.folders
        assert len(model.fingerprint) == 64


def test_ship_copies_the_model_folders_and_writes_the_index(shipped: Path, tmp_path: Path) -> None:
    """``ship``: each seed's model files under NAME/seed-i, the name's table in the index (a name shipped
    again is replaced, the others kept, the header comment kept); a bad name or folder is refused."""
    from lstmac.store.shipped import ship, shipped_models_in

    root = tmp_path / "ship"
    sources = [shipped / "b747-limits" / f"seed-{s}" for s in (0, 1)]
    (sources[0] / "training_log.csv").write_text("not shipped")
    meta = {"kind": "lstm", "plant": "b747", "row": "lstm (warm)", "command": "lstmac compare c.toml --out r"}
    first = ship("b747-real", setting="real", folders=sources, root=root, **meta)
    assert first.folders == (root / "b747-real" / "seed-0", root / "b747-real" / "seed-1")
    assert sorted(p.name for p in first.folders[0].iterdir()) == ["model.json", "weights.eqx"]
    assert first.fingerprint == shipped_models()[0].fingerprint  # the same weights as the sources
    ship("b747-limits", setting="limits", folders=sources[:1], root=root, **meta)
    again = ship("b747-real", setting="real", folders=sources[1:], root=root, **meta)
    assert [m.name for m in shipped_models_in(root)] == ["b747-real", "b747-limits"]
    assert len(again.folders) == 1 and not (root / "b747-real" / "seed-1").exists()
    assert (root / "index.toml").read_text().startswith("# The learned controllers that ship with lstmac")
    with pytest.raises(L.ConfigError, match="name takes letters"):
        ship("b747 real", setting="real", folders=sources, root=root, **meta)
    with pytest.raises(L.CheckpointError, match="is not a model folder"):
        ship("x", setting="real", folders=[tmp_path], root=root, **meta)
    assert [m.name for m in shipped_models_in(root)] == ["b747-real", "b747-limits"]
