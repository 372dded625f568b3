"""The hostile-user cases of benchmarks/hostile_cases.toml, each run as a user would (a fresh process
in an empty folder): every one ends in its named error or its correct result (slow tier; about 10 min
of processes, two at a time)."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_case_file_is_well_formed() -> None:
    cases = tomllib.loads((ROOT / "benchmarks" / "hostile_cases.toml").read_text())["case"]
    names = [c["name"] for c in cases]
    assert len(cases) >= 50 and len(set(names)) == len(names)
    for c in cases:
        assert {"surface", "class", "name", "argv"} <= set(c), c["name"]
        assert int(c.get("rc", 2)) == 0 or c.get("words"), f"{c['name']}: an error case must name its words"


@pytest.mark.slow
def test_every_hostile_case_ends_in_its_named_error_or_its_result() -> None:
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "hostile.py"), "--jobs", "2"],
        capture_output=True,
        text=True,
        timeout=3000,
    )
    failed = [ln for ln in done.stdout.splitlines() if ln.startswith(("FAIL", "       "))]
    assert done.returncode == 0, "\n".join(failed) or done.stderr[-2000:]
