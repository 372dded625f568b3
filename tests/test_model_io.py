import json

import numpy as np
import pytest

import jax

import lstmac as L
from lstmac.controllers.lstm import LSTMCompensator, LSTMNet
from lstmac.model import load_model, save_model


@pytest.fixture()
def saved(tmp_path, b747_design):
    comp = LSTMCompensator(LSTMNet(3, 8, 1, key=jax.random.PRNGKey(0)), -np.ones(3), np.ones(3))
    path = save_model(tmp_path / "model", comp, design=b747_design, dt=0.01, seed=4,
                      normalisation={"e_min": [-1, -1, -1], "e_max": [1, 1, 1]}, config={"seed": 4})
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
