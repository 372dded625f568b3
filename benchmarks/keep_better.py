"""Merge `lstmac tune` folders into a tuned TOML, keeping per kind the lower objective: each search's
best against the values the file already had, both scored by the objective now (as if the earlier
values were one more trial, so a search never makes a peer weaker by its own measure):

    python benchmarks/keep_better.py runs/tune-real-step-b747 runs/tune-real-step-wr \\
        [--into src/lstmac/config/presets/tuned.toml] [--report runs/keep_better.json]

Used when a setting's loop changed (the real setting's sampling became "step", issue 30): the
earlier J were measured on the earlier loop, so both are scored again.  Prints one line per kind.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lstmac.experiments.tuned import check_merge_target, merge_tuned, read_tuned
from lstmac.store.io import atomic_write_text

sys.path.insert(0, str(Path(__file__).parent))
from lstmac.experiments.tuned import keep_better


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=Path, help="lstmac tune output folders (each with tuned.toml)")
    ap.add_argument("--into", default="src/lstmac/config/presets/tuned.toml", help="the tuned TOML to merge into")
    ap.add_argument("--report", type=Path, help="also write the choices as JSON")
    args = ap.parse_args()
    check_merge_target(args.into)
    for folder in args.folders:
        if not (folder / "tuned.toml").is_file():
            raise SystemExit(f"{folder} holds no tuned.toml (not a finished lstmac tune folder)")
    earlier, _ = read_tuned(args.into)
    merged: dict = {}
    report = []
    for folder in args.folders:
        found, _ = read_tuned(str(folder / "tuned.toml"))
        for plant, per in found.items():
            for setting, kinds in per.items():
                for kind, tables in kinds.items():
                    trials = json.loads((folder / f"trials_{plant}_{setting}_{kind}.json").read_text())
                    old = earlier.get(plant, {}).get(setting, {}).get(kind)
                    c = keep_better(plant, setting, kind, old, tables, folder, dt=float(trials.get("dt", 0.01)))
                    merged.setdefault(plant, {}).setdefault(setting, {})[kind] = (
                        old if c["kept"] == "earlier" else tables
                    )
                    report.append({"plant": plant, "setting": setting, "kind": kind, **c})
                    old_text = "same values" if c["earlier"] is None else f"{c['earlier']:.4f}"
                    print(
                        f"{plant} / {setting} / {kind}: J {c['search']:.4f} (search) against {old_text} "
                        f"(earlier): {c['kept']} kept",
                        flush=True,
                    )
    merge_tuned(args.into, merged)
    if args.report:
        atomic_write_text(args.report, json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
