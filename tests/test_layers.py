"""The layers of the package and the one rule that holds them: a module imports only its own
layer and the layers below it (every import statement counts, those inside functions too).

    core < controllers < bounds < store < config < training < experiments < paper < speed < cli

``lstmac._errors``, ``_jax``, ``_strict``, ``_threads``, ``_faults``, ``_version`` and
``lstmac.store.io`` are utilities every layer may use.  The package's ``__init__``, ``cli`` and
``_docs`` sit on top.  The benchmark scripts use the public API only (never a private name).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "lstmac"

UTILITIES = {
    "lstmac._errors",
    "lstmac._jax",
    "lstmac._strict",
    "lstmac._threads",
    "lstmac._faults",
    "lstmac._version",
    "lstmac.store.io",
}
ORDER = ["core", "controllers", "bounds", "store", "config", "training", "experiments", "paper", "speed", "top"]


def layer_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) >= 2 and parts[1] in ORDER:
        return parts[1]
    return "top"


def module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """Every lstmac module an import statement of ``path`` names (absolute or relative)."""
    tree = ast.parse(path.read_text())
    mod = module_name(path)
    package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "lstmac"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base.split(".")[0] != "lstmac":
                continue
            for a in node.names:  # ``from lstmac.core import plots`` names the module lstmac.core.plots
                sub = f"{base}.{a.name}"
                is_module = (SRC.parent / Path(*sub.split("."))).with_suffix(".py").exists() or (
                    SRC.parent / Path(*sub.split("."))
                ).is_dir()
                out.append((node.lineno, sub if is_module else base))
    return out


SOURCES = sorted(SRC.rglob("*.py"))


def test_every_module_sits_in_a_layer() -> None:
    top = {module_name(p) for p in SOURCES if layer_of(module_name(p)) == "top"}
    assert top <= {"lstmac", "lstmac.cli", "lstmac.commands", "lstmac._docs"} | UTILITIES, (
        f"modules outside every layer: {sorted(top)}"
    )


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: module_name(p))
def test_a_module_imports_only_its_layer_and_those_below(path: Path) -> None:
    mod = module_name(path)
    if mod in UTILITIES:
        bad = [(n, i) for n, i in imports(path) if i not in UTILITIES]
        assert not bad, f"{mod} is a utility and imports {bad}"
        return
    rank = ORDER.index(layer_of(mod))
    bad = [(n, i) for n, i in imports(path) if i not in UTILITIES and i != "lstmac" and ORDER.index(layer_of(i)) > rank]
    assert not bad, f"{mod} ({layer_of(mod)}) imports from a layer above it: {bad}"


def test_only_the_bounds_and_the_loop_name_the_truth() -> None:
    """``Context.truth`` (the true uncertainty) is read in the loop and in ``bounds/`` only."""
    readers = sorted(
        module_name(p)
        for p in SOURCES
        if ".truth" in p.read_text()
        and layer_of(module_name(p)) not in ("bounds",)
        and module_name(p) != "lstmac.core.simulator"
        and module_name(p) != "lstmac.core.component"
    )
    assert not readers, f"modules outside bounds/ read the truth: {readers}"


def test_the_benchmark_scripts_use_public_names_only() -> None:
    found = []
    for script in sorted((ROOT / "benchmarks").glob("*.py")):
        tree = ast.parse(script.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("lstmac"):
                private = [a.name for a in node.names if a.name.startswith("_")]
                private += [p for p in (node.module or "").split(".") if p.startswith("_")]
                if private:
                    found.append(f"{script.name}:{node.lineno} imports private {private} from {node.module}")
    assert not found, "\n".join(found)
