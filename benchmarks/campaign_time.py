"""Where a campaign's time went, from the log of ``lstmac compare`` (its "done" line per unit):

    python benchmarks/campaign_time.py runs/benchmark.log [--by kind|case|row]

Each finished unit's line says its seconds and, of them, its compiling (``train and tables:
row/b747-large/limits/ann done (3/310, 16 s, 15 s compiling)``).  The script sums them per unit kind
(train, row, pick, bound, sweep, effort), per case and setting, or per controller row, and gives each
group's seconds less its compiling; on ``W`` workers a stage cannot take less wall time than its
units' seconds over ``W``.  A resumed campaign's log holds only the units its run finished.
"""

from __future__ import annotations

import argparse
import re
from collections import defaultdict

LINE = re.compile(
    r"^(?P<stage>[^:]+): (?P<unit>\S+(?: \([^)]*\))?) done \(\d+/\d+, (?P<s>[\d.]+) s, (?P<c>[\d.]+) s compiling\)"
)


def group_of(unit: str, by: str) -> str:
    """The group a unit's name falls in: its kind, its case and setting, or its controller row."""
    parts = unit.split("/")
    if by == "kind" or len(parts) < 3:
        return parts[0]
    if by == "case":  # a chain by its plant, an effort point by its setting
        return "/".join(parts[1:3]) if parts[0] not in ("train", "effort") else f"{parts[0]}/{parts[1]}"
    return parts[3] if parts[0] in ("row", "bound") and len(parts) > 3 else parts[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("log", help="the output of lstmac compare")
    ap.add_argument("--by", choices=("kind", "case", "row"), default="kind")
    ap.add_argument("--workers", type=int, default=2, help="the workers the campaign ran on (default 2)")
    args = ap.parse_args()
    sums: dict[str, list[float]] = defaultdict(lambda: [0, 0.0, 0.0])
    with open(args.log, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            m = LINE.match(line.strip())
            if m:
                g = sums[group_of(m["unit"], args.by)]
                g[0] += 1
                g[1] += float(m["s"])
                g[2] += float(m["c"])
    if not sums:
        raise SystemExit(f"{args.log}: no 'done' line of lstmac compare")
    w = args.workers
    print(f"| {args.by} | units | seconds | compiling s | seconds less compiling | seconds / {w} workers |")
    print("| --- | --- | --- | --- | --- | --- |")
    total = [0, 0.0, 0.0]
    for name, (n, s, c) in sorted(sums.items(), key=lambda kv: -kv[1][1]):
        print(f"| {name} | {n} | {s:.0f} | {c:.0f} | {s - c:.0f} | {s / w:.0f} |")
        total = [total[0] + n, total[1] + s, total[2] + c]
    n, s, c = total
    print(f"| **all** | {n} | {s:.0f} | {c:.0f} | {s - c:.0f} | {s / w:.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
