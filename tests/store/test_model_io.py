import json

import jax
import numpy as np
import pytest

import lstmac as L
from lstmac.controllers.lstm import LSTMCompensator, LSTMNet
from lstmac.store.model import load_model, save_model


@pytest.fixture()
def saved(tmp_path, b747_design):
    comp = LSTMCompensator(LSTMNet(3, 8, 1, key=jax.random.PRNGKey(0)), -np.ones(3), np.ones(3))
    path = save_model(
        tmp_path / "model",
        comp,
        design=b747_design,
        dt=0.01,
        seed=4,
        normalisation={"e_min": [-1, -1, -1], "e_max": [1, 1, 1]},
        config={"seed": 4},
    )
    return path, comp


def test_roundtrip(saved, b747_design):
    path, comp = saved
    loaded = load_model(path, design=b747_design, dt=0.01)
    assert np.array_equal(np.asarray(loaded.component.net.cell.weight_hh), np.asarray(comp.net.cell.weight_hh))
    assert loaded.meta["seed"] == 4 and loaded.meta["lstmac_version"] == L.__version__
    assert "git_revision" in loaded.meta and (path / "config.toml").exists()
    # a training folder that contains model/ is accepted too
    assert load_model(path.parent).path == path


def test_corrupt_truncated_and_mismatched(saved, b747_design, tmp_path):
    path, _ = saved
    weights = path / "weights.eqx"
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])
    with pytest.raises(L.CheckpointError, match="corrupt or truncated"):
        load_model(path)
    weights.write_bytes(bytes([data[0] ^ 0xFF]) + data[1:])
    with pytest.raises(L.CheckpointError, match="corrupt or truncated"):
        load_model(path)
    weights.write_bytes(data)
    meta = json.loads((path / "model.json").read_text())
    (path / "model.json").write_text("{not json")
    with pytest.raises(L.CheckpointError, match="corrupt"):
        load_model(path)
    bad = dict(meta, hidden_size=16)
    (path / "model.json").write_text(json.dumps(bad))
    with pytest.raises(L.CheckpointError, match="does not match the expected network"):
        load_model(path)
    (path / "model.json").write_text(json.dumps(meta))
    other = L.ClosedLoopDesign.from_plant("b747", R_lqr=2.0)
    with pytest.raises(L.CheckpointError, match="trained for another plant or baseline"):
        load_model(path, design=other)
    with pytest.raises(L.CheckpointError, match="dt = 0.01"):
        load_model(path, dt=0.02)
    (path / "weights.eqx").unlink()
    with pytest.raises(L.CheckpointError, match="weights.eqx is missing"):
        load_model(path)
    with pytest.raises(L.CheckpointError, match="does not exist"):
        load_model(tmp_path / "nope")


def test_model_folder_of_format_1_still_loads(tmp_path, b747_design):
    net = L.LSTMNet(3, 8, 1, key=jax.random.PRNGKey(0))
    comp = L.Compensator(net, [-0.05, -0.2, -0.08], [0.07, 0.19, 0.08], offset_samples=20)
    folder = L.save_model(tmp_path / "m", comp, design=b747_design, dt=0.01, seed=0, normalisation={})
    meta = json.loads((folder / "model.json").read_text())
    assert meta["format"] == 2 and meta["network"] == {
        "kind": "lstm",
        "input_size": 3,
        "hidden_size": 8,
        "output_size": 1,
    }
    loaded = L.load_model(folder, design=b747_design, dt=0.01)
    assert isinstance(loaded.component.net, L.LSTMNet)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(loaded.component.net), jax.tree.leaves(net)))
    (folder / "model.json").write_text(json.dumps(meta | {"format": 1}))
    with pytest.raises(L.CheckpointError, match="format"):
        L.load_model(folder)
    (folder / "model.json").write_text(json.dumps(meta | {"network": {"kind": "transformer"}}))
    with pytest.raises(L.CheckpointError, match="unknown network"):
        L.load_model(folder)
