"""Copy the tables that a docs page quotes from a campaign's report page, so that every number on the
page is the last run's: docs/benchmark.md from docs/benchmark_results.md (the report of `lstmac compare
campaigns/peers.toml`), docs/residual.md from docs/residual_b747_results.md and
docs/residual_wing_rock_results.md (campaigns/residual-b747.toml, campaigns/residual-wing-rock.toml):

    python benchmarks/inject_tables.py            # rewrite the pages in place
    python benchmarks/inject_tables.py --check    # exit 1 if a quoted table differs from the results

Each entry of :data:`QUOTES` names a page, a line of it (the table after it is replaced), the results page
and the heading there whose first table it quotes.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

#: per page: (the line on the page before the table, the results page, its heading before the table)
QUOTES: dict[str, list[tuple[str, str, str]]] = {
    "docs/benchmark.md": [
        (anchor, "docs/benchmark_results.md", heading)
        for anchor, heading in [
            ("### The gap each setting leaves", "## The gap each setting leaves"),
            ("### Under the actuator limits (b747", "## b747 in the limits setting"),
            ("### The real setting (limits,", "## b747 in the real setting"),
            ("On wing-rock-test x 0.5 (0-110 s;", "## wing-rock: wing-rock, wing-rock-test x 0.5"),
            ("On the 100 random wing-rock schedules", "## wing-rock-random: wing-rock, random"),
            ("On the first 10 of the 100 random wing-rock schedules", "## wing-rock-random with the "),
            ("The ideal setting at dt = 0.0025 s, paper-test x 1", "## b747-large-fine"),
            ("The ideal setting at dt = 0.0025 s, 50 random schedules", "## b747-random-fine"),
        ]
    ],
    "docs/residual.md": [
        (
            "The b747 in the limits setting, against the peers",
            "docs/residual_b747_results.md",
            "### b747, limits: Monte",
        ),
        ("The b747 in the real setting, against the peers", "docs/residual_b747_results.md", "### b747, real: Monte"),
        ("The b747's gap to the measured limit", "docs/residual_b747_results.md", "## The gap each setting"),
        ("The b747's training cost", "docs/residual_b747_results.md", "## Training cost"),
        ("The peak after each switch of paper-test x 1", "docs/figures/estimates/switch_peaks_real.md", "Peak e_q"),
        (
            "Wing rock in the limits setting, against the peers",
            "docs/residual_wing_rock_results.md",
            "### wing-rock, limits: Monte",
        ),
        (
            "Wing rock in the real setting, against the peers",
            "docs/residual_wing_rock_results.md",
            "### wing-rock, real: Monte",
        ),
    ],
}


def first_table(lines: list[str], start: int) -> tuple[int, int]:
    """The [begin, end) line range of the first markdown table at or after ``start``."""
    i = start
    while i < len(lines) and not lines[i].startswith("| "):
        i += 1
    j = i
    while j < len(lines) and lines[j].startswith("| "):
        j += 1
    return i, j


def inject(page: list[str], quotes: list[tuple[str, str, str]], root: Path) -> tuple[list[str], list[str]]:
    """The page with every quoted table replaced; and the quotes whose anchor, page or heading is missing."""
    out, missing = list(page), []
    for anchor, source, heading in quotes:
        path = root / source
        results = path.read_text().splitlines() if path.is_file() else []
        a = next((k for k, ln in enumerate(out) if ln.startswith(anchor)), None)
        h = next((k for k, ln in enumerate(results) if ln.startswith(heading)), None)
        if a is None or h is None:
            missing.append(f"{anchor!r} -> {source}: {heading!r}")
            continue
        hb, he = first_table(results, h + 1)
        ab, ae = first_table(out, a + 1)
        out[ab:ae] = results[hb:he]
    return out, missing


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--root", type=Path, default=Path("."), help="the project's root (default: here)")
    ap.add_argument("--check", action="store_true", help="exit 1 if a quoted table differs from its results")
    args = ap.parse_args(argv)
    bad = 0
    for name, quotes in QUOTES.items():
        path = args.root / name
        page = path.read_text().splitlines()
        new, missing = inject(page, quotes, args.root)
        for m in missing:
            print(f"{name}: not quoted (anchor or heading missing): {m}")
        if args.check:
            bad += int(new != page)
            continue
        path.write_text("\n".join(new) + "\n")
        print(f"wrote {name}: {len(quotes) - len(missing)} table(s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
