"""The user guide (mkdocs.yml, docs/): it builds with --strict, its generated reference pages name
every config key and every command, and (slow tier) every code block of its guide pages runs.

A page's blocks run in order in one empty folder: a ``toml`` block with a ``title="FILE"`` is
written to FILE, a ``bash`` block runs in bash (``set -e``), the ``python`` blocks of a page run
together as one script.  ``console`` blocks (installs, a cluster's machines) are shown, not run."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```\s*$", re.S | re.M)


def blocks(page: str) -> list[tuple[str, str, str]]:
    """``(language, attributes, code)`` of each fenced block of a page."""
    return [(m.group(1), m.group(2), m.group(3)) for m in BLOCK.finditer((ROOT / "docs" / page).read_text())]


#: every page of the site with a block that runs (bash or python)
GUIDE = sorted(
    p.name for p in (ROOT / "docs").glob("*.md") if any(lang in ("bash", "python") for lang, _, _ in blocks(p.name))
)


@pytest.mark.slow
def test_the_guide_builds_strict(tmp_path):
    pytest.importorskip("mkdocs")
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"},
    )
    assert res.returncode == 0, res.stderr[-3000:]
    pages = list((tmp_path / "site").rglob("index.html"))
    assert len(pages) >= 25
    config = (tmp_path / "site" / "reference" / "config" / "index.html").read_text()
    cli = (tmp_path / "site" / "reference" / "cli" / "index.html").read_text()
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    assert "normalisation_runs" in config and "rate_max" in config
    assert "lstmac sweep" in cli and "--scheduler" in cli
    assert "register_plant" in api and "run_benchmark" in api and "schedule_name" in api


def test_the_config_reference_names_every_key():
    from pydantic import BaseModel

    from lstmac._docs import config_reference
    from lstmac.config.schema import Config

    text = config_reference()

    def walk(model, prefix=""):
        for name, field in model.model_fields.items():
            assert f"| `{field.alias or name}` |" in text, f"{prefix}{name} is missing"
            for arg in (field.annotation, *getattr(field.annotation, "__args__", ())):
                if isinstance(arg, type) and issubclass(arg, BaseModel):
                    assert f"## `[{prefix}{name}]`" in text
                    walk(arg, f"{prefix}{name}.")

    walk(Config)


def test_the_cli_reference_names_every_command_and_option():
    import argparse

    from lstmac._docs import cli_reference
    from lstmac.cli import build_parser

    text = cli_reference()
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        if name == "bench":
            continue
        assert f"## `lstmac {name}`" in text
        for act in p._actions:
            for flag in act.option_strings:
                if flag not in ("-h", "--help", "--debug"):
                    assert f"`{flag}" in text, f"{name} {flag}"


def test_the_guide_pages_have_blocks_that_run():
    assert {"installation.md", "tutorial.md", "cluster.md", "api.md", "controllers.md"} <= set(GUIDE)
    assert sum(lang in ("bash", "python") for p in GUIDE for lang, _, _ in blocks(p)) >= 15
    assert sum(lang == "toml" and "title=" in attrs for p in GUIDE for lang, attrs, _ in blocks(p)) >= 2
    langs = {lang for p in (ROOT / "docs").glob("*.md") for lang, _, _ in blocks(p.name)}
    assert langs <= {"bash", "python", "console", "toml", "text"}, langs  # nothing runs unnoticed


DRIVER = """
import sys, traceback
g = {"__name__": "__main__"}
buf = []
for line in sys.stdin:
    if line.rstrip("\\n") == "#--END-BLOCK--":
        try:
            exec(compile("".join(buf), "<block>", "exec"), g)
            print("#--OK--", flush=True)
        except BaseException:
            traceback.print_exc()
            sys.stderr.flush()
            print("#--FAIL--", flush=True)
        buf = []
    else:
        buf.append(line)
"""


@pytest.mark.slow
@pytest.mark.parametrize("page", GUIDE)
def test_the_code_blocks_of_the_guide_run(page, tmp_path):
    env = {
        **os.environ,
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "MPLBACKEND": "Agg",
    }
    env.pop("LSTMAC_FAULT", None)
    err = open(tmp_path / "python-stderr.txt", "w")
    py = subprocess.Popen(
        [sys.executable, "-c", DRIVER],
        cwd=tmp_path,
        env=env,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=err,
        text=True,
    )
    ran = 0
    try:
        for lang, attrs, code in blocks(page):  # in the page's order, python in one interpreter
            if lang == "toml":
                m = re.search(r'title="([^"]+)"', attrs)
                if m:
                    (tmp_path / m.group(1)).write_text(code)
            elif lang == "bash":
                res = subprocess.run(
                    ["bash", "-e", "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900
                )
                assert res.returncode == 0, f"{page}: {code}\n{res.stderr[-3000:]}"
                ran += 1
            elif lang == "python":
                py.stdin.write(code + "\n#--END-BLOCK--\n")
                py.stdin.flush()
                while True:
                    line = py.stdout.readline()
                    assert line, (
                        f"{page}: the interpreter ended: {(tmp_path / 'python-stderr.txt').read_text()[-3000:]}"
                    )
                    if line.startswith("#--OK--"):
                        break
                    assert not line.startswith("#--FAIL--"), (
                        f"{page}: {code}\n{(tmp_path / 'python-stderr.txt').read_text()[-3000:]}"
                    )
                ran += 1
    finally:
        py.stdin.close()
        py.wait(timeout=60)
        err.close()
    assert ran >= 1
