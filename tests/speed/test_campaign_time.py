"""benchmarks/campaign_time.py: a campaign log's "done" lines summed per kind, case and row."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "benchmarks" / "campaign_time.py"

LOG = """compare on 2 worker(s) at tcp://127.0.0.1:40525
train and tables: train/b747/ann+lstm (supervised) done (1/5, 780 s, 80 s compiling)
train and tables: row/b747-large/limits/ann done (2/5, 16 s, 15 s compiling)
train and tables: bound/b747-random/limits/mpc-measured done (3/5, 149 s, 17 s compiling)
train and tables: pick/b747-random/limits/3 done (4/5, 242 s, 44 s compiling)
a warning line
learned rows: row/b747-large/limits/ann+lstm (supervised) done (1/1, 30 s, 10 s compiling)
train and tables: effort/limits/15 done (1/2, 3 s, 3 s compiling)
train and tables: effort/limits/70 done (2/2, 2 s, 1 s compiling)
"""


def _run(tmp_path: Path, *args: str) -> str:
    log = tmp_path / "compare.log"
    log.write_text(LOG)
    out = subprocess.run([sys.executable, str(SCRIPT), str(log), *args], capture_output=True, text=True, check=True)
    return out.stdout


def test_the_units_are_summed_per_kind_with_their_compiling_and_their_share_of_the_workers(tmp_path: Path) -> None:
    rows = {line.split(" | ")[0].strip("| "): line for line in _run(tmp_path).splitlines()[2:]}
    assert rows["row"] == "| row | 2 | 46 | 25 | 21 | 23 |"
    assert rows["train"] == "| train | 1 | 780 | 80 | 700 | 390 |"
    assert rows["effort"] == "| effort | 2 | 5 | 4 | 1 | 2 |"
    assert rows["**all**"] == "| **all** | 7 | 1222 | 170 | 1052 | 611 |"


def test_a_learned_row_is_its_own_row_and_a_case_groups_its_settings(tmp_path: Path) -> None:
    by_row = _run(tmp_path, "--by", "row")
    assert "| ann+lstm (supervised) | 1 | 30 |" in by_row and "| ann | 1 | 16 |" in by_row
    by_case = _run(tmp_path, "--by", "case", "--workers", "1")
    assert "| b747-random/limits | 2 | 391 | 61 | 330 | 391 |" in by_case
    assert "| train/b747 | 1 | 780 |" in by_case and "| effort/limits | 2 | 5 |" in by_case


def test_a_log_without_a_finished_unit_is_refused_by_name(tmp_path: Path) -> None:
    log = tmp_path / "empty.log"
    log.write_text("compare on 2 worker(s)\n")
    out = subprocess.run([sys.executable, str(SCRIPT), str(log)], capture_output=True, text=True)
    assert out.returncode != 0 and "no 'done' line" in out.stderr
