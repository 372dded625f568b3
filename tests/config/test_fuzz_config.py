"""Fuzzing (hypothesis) of what users hand lstmac: TOML configs (every section, the comparison
settings, every component's table), model folders, tuned tables, ``--model`` specs and the
components' Python constructors.  Every case ends in a valid result or an lstmac error that names
the problem, never another exception."""

from __future__ import annotations

import json
import shutil
import tomllib

import jax
import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lstmac as L
from lstmac.config import Config, build, resolve_config
from lstmac.controllers.registry import config_for, get, kinds
from lstmac.experiments.benchmark import parse_model_specs
from lstmac.experiments.tuned import check_tuned

SECTIONS = {
    "plant": ["preset", "A_p", "B_p", "C_p", "state_names", "limits", "A_true", "bogus"],
    "baseline": ["Q_lqr", "R_lqr", "Q_lyap", "K", "bogus"],
    "controller": ["kind", "ann", "model", "lstm", "oracle", "l1", "mrac", "cl-mrac", "deep-mrac", "lb-lstm", "bogus"],
    "uncertainty": ["preset", "segments", "scale", "name", "bogus"],
    "reference": ["kind", "amplitude", "t_start", "period", "width", "expr", "bogus"],
    "actuator": ["saturation", "u_min", "u_max", "rate_max", "lag", "bogus"],
    "sensors": ["noise_std", "bandwidth_hz", "delay", "delay_on", "bogus"],
    "simulation": ["dt", "duration", "method", "bogus"],
    "metrics": ["windows", "band", "cutoff_hz", "bogus"],
    "train": ["episodes", "scales", "hidden_size", "lr", "T", "method", "network", "bogus"],
    "stability": ["eps_N", "b_x", "C_m", "bogus"],
}
scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(
        [
            "b747",
            "paper-test",
            "ann",
            "ann+lstm",
            "oracle",
            "rk4",
            "step",
            "x1*x2",
            "nope",
            "",
            "baseline",
            "recipe",
            "lstm",
            "none",
            "1/0",
            "limits",
            "real",
            "ideal",
            "command",
            "measurement",
            "10",
            "true",
        ]
    ),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(["a", "n_hidden", "F", "start", "end", "expr", "model"]), inner, max_size=3),
    ),
    max_leaves=8,
)


@st.composite
def configs(draw):
    data = {}
    for section in draw(st.lists(st.sampled_from([*SECTIONS, "seed", "setting", "junk"]), max_size=4, unique=True)):
        if section in ("seed", "setting", "junk"):
            data[section] = draw(scalars)
            continue
        keys = draw(st.lists(st.sampled_from(SECTIONS[section]), max_size=3, unique=True))
        data[section] = {k: draw(values) for k in keys} if draw(st.booleans()) else draw(values)
    return data


def _drop_none(obj):
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj if v is not None]
    return obj


FOUND: dict[str, int] = {}


@settings(max_examples=400, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(configs())
def test_fuzz_configs_validate_and_build_or_fail_clearly(data):
    FOUND["configs"] = FOUND.get("configs", 0) + 1
    try:
        text = tomli_w.dumps(_drop_none(data))  # what a TOML file could hold
        data = tomllib.loads(text)
    except (TypeError, ValueError, OverflowError):
        data = _drop_none(data)  # not TOML-representable: still a Python dict layer
    try:
        cfg = resolve_config(data, source="fuzz")
    except L.LstmacError as exc:
        assert str(exc)
        return
    assert isinstance(cfg, Config)
    try:
        exp = build(cfg)
    except L.LstmacError as exc:
        assert str(exc)
        return
    assert np.all(np.isfinite(exp.design.K))


@pytest.fixture(scope="module")
def model_folder(tmp_path_factory, b747_design):
    net = L.LSTMNet(3, 4, 1, key=jax.random.PRNGKey(0))
    comp = L.Compensator(net, [-0.05, -0.2, -0.08], [0.07, 0.19, 0.08], offset_samples=20)
    folder = tmp_path_factory.mktemp("model") / "m"
    L.save_model(folder, comp, design=b747_design, dt=0.01, seed=0, normalisation={}, config={"seed": 0})
    return folder


@settings(
    max_examples=300, deadline=3000, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow]
)
@given(
    target=st.sampled_from(["weights.eqx", "model.json", "config.toml"]),
    action=st.sampled_from(["truncate", "flip", "delete", "replace-json", "format"]),
    where=st.floats(0, 1),
    bit=st.integers(0, 7),
    junk=values,
)
def test_fuzz_model_folders_load_or_fail_clearly(
    model_folder, tmp_path_factory, b747_design, target, action, where, bit, junk
):
    FOUND["models"] = FOUND.get("models", 0) + 1
    folder = tmp_path_factory.mktemp("case") / "m"
    shutil.copytree(model_folder, folder)
    path = folder / target
    data = bytearray(path.read_bytes())
    if action == "truncate":
        path.write_bytes(bytes(data[: int(where * len(data))]))
    elif action == "flip":
        i = min(int(where * len(data)), len(data) - 1)
        data[i] ^= 1 << bit
        path.write_bytes(bytes(data))
    elif action == "delete":
        path.unlink()
    elif action == "replace-json":
        try:
            path.write_text(json.dumps(junk))
        except (TypeError, ValueError):
            path.write_text("{")
    else:  # another version's folder
        meta = json.loads((folder / "model.json").read_text())
        meta["format"] = junk if not isinstance(junk, float) else 99
        (folder / "model.json").write_text(json.dumps(meta, default=str))
    try:
        loaded = L.load_model(folder, design=b747_design, dt=0.01)
    except L.LstmacError as exc:
        assert str(exc)
        return
    # what loads is the intact model (a flip that changes nothing, e.g. in JSON whitespace)
    ref = L.load_model(model_folder)
    assert all(
        np.array_equal(a, b) for a, b in zip(jax.tree.leaves(loaded.component.net), jax.tree.leaves(ref.component.net))
    )


# ------------------------------------------------------------------ component tables
KINDS = [k for k in kinds() if k not in ("lstm", "gru")]  # the compensators need a model folder


@st.composite
def component_tables(draw):
    kind = draw(st.sampled_from(kinds()))
    fields = [*get(kind).Config.model_fields, "bogus"]
    keys = draw(st.lists(st.sampled_from(fields), max_size=4, unique=True))
    return kind, {k: draw(values) for k in keys}


@settings(max_examples=300, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(component_tables())
def test_fuzz_component_tables_validate_or_fail_clearly(case):
    FOUND["component tables"] = FOUND.get("component tables", 0) + 1
    kind, table = case
    try:
        cfg = config_for(kind, table)
    except L.LstmacError as exc:
        assert str(exc) and f"[controller.{kind}]" in str(exc)
        return
    assert isinstance(cfg, get(kind).Config)


# ------------------------------------------------------------------ the components' constructors
@st.composite
def constructor_calls(draw):
    kind = draw(st.sampled_from([*KINDS, "sensors"]))
    if kind == "sensors":
        names = ["noise_std", "bandwidth_hz", "delay", "delay_on", "n_p"]
    else:
        names = [n for n in get(kind).Config.model_fields if n != "model"] + ["dt", "bogus"]
    keys = draw(st.lists(st.sampled_from(names), max_size=3, unique=True))
    return kind, {k: draw(values) for k in keys}


@settings(
    max_examples=200, deadline=5000, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)
@given(call=constructor_calls())
def test_fuzz_component_constructors_build_or_fail_clearly(b747_design, call):
    FOUND["constructors"] = FOUND.get("constructors", 0) + 1
    kind, kwargs = call
    try:
        if kind == "sensors":
            noise = kwargs.pop("noise_std", None)
            L.Sensors(noise, **kwargs)
        elif kind == "ann":
            L.AdaptiveNN(b747_design, **{k: v for k, v in kwargs.items() if k not in ("V0_low", "V0_high", "dt")})
        elif kind in ("oracle", "oracle-measured"):  # the cancellers take no design
            get(kind)(**kwargs)
        else:
            get(kind)(b747_design, **kwargs)
    except L.LstmacError as exc:
        assert str(exc)
    except TypeError as exc:  # an unknown keyword (e.g. "bogus"): Python's own error names it
        assert "unexpected keyword argument" in str(exc) or "positional argument" in str(exc), exc


# ------------------------------------------------------------------ tuned tables and --model specs
names = st.sampled_from(
    [
        "b747",
        "wing-rock",
        "b474",
        "limits",
        "ideal",
        "real",
        "all",
        "l1",
        "mrac",
        "ann",
        "ann+lstm",
        "cl-mrac",
        "lstm",
        "omega",
        "gamma",
        "F",
        "features",
        "bogus",
        "",
    ]
)
tuned_values = st.recursive(
    st.one_of(scalars, st.dictionaries(names, scalars, max_size=2)),
    lambda inner: st.dictionaries(names, inner, max_size=3),
    max_leaves=10,
)


@settings(max_examples=300, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(tuned_values)
def test_fuzz_tuned_tables_check_or_fail_clearly(data):
    FOUND["tuned tables"] = FOUND.get("tuned tables", 0) + 1
    try:
        out = check_tuned(data, "fuzz.toml")
    except L.LstmacError as exc:
        assert str(exc).startswith("fuzz.toml: [")
        return
    for plant, per in out.items():  # what passes is a plant, a setting, a kind and its components
        for setting, kinds_ in per.items():
            assert plant in ("b747", "wing-rock") and setting in ("ideal", "limits", "real")
            for kind, comps in kinds_.items():
                assert set(comps) <= set(kind.split("+"))


specs = st.lists(
    st.one_of(st.builds(lambda k, d: f"{k}={d}", names, st.sampled_from(["runs/m", "", "a=b", "x"])), names), max_size=3
)


@settings(max_examples=200, deadline=1000)
@given(specs)
def test_fuzz_model_specs_parse_or_fail_clearly(given_specs):
    FOUND["model specs"] = FOUND.get("model specs", 0) + 1
    try:
        out = parse_model_specs(given_specs)
    except L.LstmacError as exc:
        assert "--model" in str(exc)
        return
    assert set(out) <= {"lstm", "gru"} and len(out) == len(given_specs)
