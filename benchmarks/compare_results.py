"""Two renderings of the comparison, row by row: what changed between two runs of peers.py.

    python benchmarks/compare_results.py --before 85c2361 --after docs/benchmark_results.md \\
        --kinds ann mrac cl-mrac l1 deep-mrac lb-lstm

``--before`` and ``--after`` are files, or git revisions (then their docs/benchmark_results.md).
For the b747 headline tables (limits and real: paper-test x 1 and the 200-schedule Monte Carlo
benchmark) it prints each kind's peak error on paper-test x 1, its Monte Carlo median and 90th
percentile peak error and its diverged runs, before -> after, as a markdown table.  It reads the
rendered tables only (no computation).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

RESULTS = "docs/benchmark_results.md"


def read(where: str) -> str:
    if Path(where).is_file():
        return Path(where).read_text()
    return subprocess.run(["git", "show", f"{where}:{RESULTS}"], capture_output=True, text=True, check=True).stdout


def headline(text: str, setting: str) -> dict[str, list[str]]:
    """``{kind: cells}`` of the headline table of a setting."""
    start = text.index(f"## b747 in the {setting} setting")
    rows = {}
    for line in text[start:].split("\n\n")[1].splitlines()[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        rows[cells[0].strip("`")] = cells
    return rows


def cell(cells: list[str], i: int) -> str:
    """A cell without its bracketed ratios and seed ranges."""
    return cells[i].split(" [")[0].split(" (")[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", required=True)
    ap.add_argument("--after", default=RESULTS)
    ap.add_argument("--kinds", nargs="+", default=["ann", "mrac", "cl-mrac", "l1", "deep-mrac", "lb-lstm"])
    args = ap.parse_args()
    old, new = read(args.before), read(args.after)
    print("| setting | kind | paper-test x 1 peak | Monte Carlo peak median / p90 | diverged |")
    print("| --- | --- | --- | --- | --- |")
    for setting in ("limits", "real"):
        a, b = headline(old, setting), headline(new, setting)
        for kind in args.kinds:
            if kind in a and kind in b:
                print(
                    f"| {setting} | `{kind}` | {cell(a[kind], 1)} -> {cell(b[kind], 1)} | "
                    f"{cell(a[kind], 4)} -> {cell(b[kind], 4)} | {a[kind][7]} -> {b[kind][7]} |"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
