"""Copy the tables that docs/benchmark.md quotes from docs/benchmark_results.md (the report of
`lstmac compare campaigns/benchmark.toml`), so
that every number on that page is the last run's:

    python benchmarks/inject_tables.py            # rewrite docs/benchmark.md in place
    python benchmarks/inject_tables.py --check    # exit 1 if a quoted table differs from the results

Each entry of :data:`QUOTES` names a line of benchmark.md (the table after it is replaced) and the
heading of benchmark_results.md whose first table it quotes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: (the line in benchmark.md before the table, the heading in benchmark_results.md before the table)
QUOTES = [
    ("### The gap each setting leaves", "## The gap each setting leaves"),
    ("### Under the actuator limits (b747", "## b747 in the limits setting"),
    ("### The real setting (limits,", "## b747 in the real setting"),
    ("On wing-rock-test x 0.5 (0-110 s;", "## wing-rock: wing-rock, wing-rock-test x 0.5"),
    ("On the 100 random wing-rock schedules", "## wing-rock-random: wing-rock, random"),
    ("On the first 10 of the 100 random wing-rock schedules", "## wing-rock-random with the "),
    ("The ideal setting at dt = 0.0025 s, paper-test x 1", "## b747-large-fine"),
    ("The ideal setting at dt = 0.0025 s, 50 random schedules", "## b747-random-fine"),
]


def first_table(lines: list[str], start: int) -> tuple[int, int]:
    """The [begin, end) line range of the first markdown table at or after ``start``."""
    i = start
    while i < len(lines) and not lines[i].startswith("| "):
        i += 1
    j = i
    while j < len(lines) and lines[j].startswith("| "):
        j += 1
    return i, j


def inject(page: list[str], results: list[str]) -> tuple[list[str], list[str]]:
    """The page with every quoted table replaced; and the quotes whose anchor or heading is missing."""
    out, missing = list(page), []
    for anchor, heading in QUOTES:
        a = next((k for k, ln in enumerate(out) if ln.startswith(anchor)), None)
        h = next((k for k, ln in enumerate(results) if ln.startswith(heading)), None)
        if a is None or h is None:
            missing.append(f"{anchor!r} -> {heading!r}")
            continue
        hb, he = first_table(results, h + 1)
        ab, ae = first_table(out, a + 1)
        out[ab:ae] = results[hb:he]
    return out, missing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--page", type=Path, default=Path("docs/benchmark.md"))
    ap.add_argument("--results", type=Path, default=Path("docs/benchmark_results.md"))
    ap.add_argument("--check", action="store_true")
    args = ap.parse_args(argv)
    page = args.page.read_text().splitlines()
    new, missing = inject(page, args.results.read_text().splitlines())
    for m in missing:
        print(f"not quoted (anchor or heading missing): {m}")
    if args.check:
        return 0 if new == page else 1
    args.page.write_text("\n".join(new) + "\n")
    print(f"wrote {args.page}: {len(QUOTES) - len(missing)} table(s) from {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
