"""The package's layout: one source of defaults, no process-wide state on import, the import graph
(the configuration schema never pulls in the trainer), one MAX_SEED, the version read without
importing the package, and the plant presets' experiments."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from importlib import resources
from pathlib import Path

import lstmac as L
from lstmac.config import Config

SRC = Path(L.__file__).resolve().parent


def _module_imports(path: Path) -> set[str]:
    """The lstmac modules and the external packages a file imports at module level."""
    tree = ast.parse(path.read_text())
    rel = path.relative_to(SRC.parent).with_suffix("")
    package = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts)
    out: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, *(node.module.split(".") if node.module else [])])
            out.add(mod)
            if node.module is None or node.level:
                out |= {f"{mod}.{a.name}" for a in node.names}
    return out


def _closure(module: str) -> set[str]:
    """Every module a module imports at module level, transitively (lstmac's own are followed;
    the package facades' __init__ files are not: importing a submodule needs them only for its path)."""
    seen: set[str] = set()
    todo = [module]
    while todo:
        mod = todo.pop()
        if mod in seen:
            continue
        seen.add(mod)
        if not mod.startswith("lstmac"):
            continue
        parts = mod.split(".")[1:]
        path = SRC.joinpath(*parts).with_suffix(".py")
        if not path.exists():
            path = SRC.joinpath(*parts, "__init__.py")
            if not path.exists() or mod != module:
                continue
        todo += sorted(_module_imports(path))
    return seen


def test_reading_a_config_never_imports_the_trainer():
    """The schema (and training's config) import neither the trainer, its worker pool, the
    optimiser library nor threads."""
    for module in ("lstmac.config.schema", "lstmac.config.training"):
        deps = _closure(module)
        assert "lstmac.config.training" in deps or module == "lstmac.config.training"
        banned = {
            "lstmac.training.trainer",
            "lstmac.training.seeds",
            "lstmac.training.runs",
            "lstmac.config.assembly",
            "lstmac.core.simulator",
            "optax",
            "concurrent.futures",
            "threading",
        }
        assert not deps & banned, (module, deps & banned)


def test_one_max_seed_and_the_version_read_without_the_package():
    defined = [p for p in SRC.rglob("*.py") if "\nMAX_SEED = " in "\n" + p.read_text()]
    assert [p.name for p in defined] == ["budget.py"]
    assert L.config.MAX_SEED is L.core.budget.MAX_SEED == 2**63 - 1
    io_imports = _module_imports(SRC / "store" / "io.py")
    assert "lstmac" not in io_imports and "lstmac._version" in io_imports
    assert L.__version__ == L._version.__version__


def test_every_plant_preset_has_its_experiments():
    """A plant preset brings its schedule, command and design to every command."""
    from lstmac.config.schema import PLANT_EXPERIMENTS, load_config
    from lstmac.core.plant import PLANT_PRESETS

    assert set(PLANT_EXPERIMENTS) == set(PLANT_PRESETS)
    wr = load_config(None, {"plant": {"preset": "wing-rock"}}, command="simulate")
    assert wr.uncertainty.preset == "wing-rock-test" and wr.reference.kind == "square"
    assert wr.baseline.Q_lqr == [10.0, 1.0, 10.0]
    tr = load_config(None, {"plant": {"preset": "wing-rock"}}, command="train")
    assert tr.train.uncertainty == "wing-rock-train"
    sat = load_config(None, {"plant": {"preset": "wing-rock"}}, command="train_saturation")
    assert sat.actuator.saturation and sat.train.uncertainty == "wing-rock-train" and sat.train.scales == [0.2, 0.5]
    b747 = load_config(None, {}, command="train_saturation")
    assert b747.plant.preset == "b747" and b747.train.scales == [0.05, 0.12]
    # a file that chooses the plant gets its experiment too; what the file itself sets still wins
    mine = load_config(None, {"plant": {"preset": "wing-rock"}, "reference": {"amplitude": 0.2}}, command="simulate")
    assert mine.reference.kind == "square" and mine.reference.amplitude == 0.2


def test_presets_hold_only_what_differs_from_the_defaults():
    """One source of defaults: no preset TOML repeats a default of the config models, or, for
    the presets of ``lstmac reproduce --config`` (``reproduce_*.toml``), of the reproduction
    (``reproduce.toml`` over the config models)."""
    from lstmac.config import experiment_defaults, load_config

    defaults = Config().model_dump(mode="json")
    reproduction = load_config(None, {}, base=experiment_defaults("reproduce")).model_dump(mode="json")

    def walk(data, ref, where):
        for key, val in data.items():
            if isinstance(val, dict) and isinstance(ref.get(key), dict):
                yield from walk(val, ref[key], f"{where}.{key}")
            elif key in ref:
                yield f"{where}.{key}", val, ref[key]

    folder = resources.files("lstmac").joinpath("config", "presets")
    checked = 0
    for entry in folder.iterdir():
        if not entry.name.endswith(".toml"):
            continue
        data = tomllib.loads(entry.read_text())
        base = reproduction if entry.name.startswith("reproduce_") else defaults
        for path, val, ref in walk(data, base, entry.name):
            checked += 1
            assert val != ref, f"{path} = {val!r} repeats the default"
    assert checked >= 5


def test_import_changes_no_process_state():
    """Importing lstmac sets float64 only: no XLA device flags, no matplotlib backend."""
    import os

    code = (
        "import os, lstmac, lstmac.core.plots, lstmac.paper.reproduce, matplotlib, jax; "
        "print(os.environ.get('XLA_FLAGS'), len(jax.devices('cpu')), jax.config.jax_enable_x64, "
        "matplotlib.get_backend())"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "LSTMAC_CPU_DEVICES")} | {"MPLBACKEND": "svg"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    ).stdout.split()
    assert out == ["None", "1", "True", "svg"]
