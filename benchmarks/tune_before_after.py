"""The tuning objective J of two tuned tables, kind by kind: an earlier tune against the current one.

    python benchmarks/tune_before_after.py --before 85c2361 --plant b747 --setting limits

``--before`` is a git revision whose ``src/lstmac/config/presets/tuned.toml`` holds the earlier values
(``--after`` another, default the working tree's file).  J is the search's own objective
(``lstmac.experiments.tuning.tuning_objective``: the mean over the two training runs of (RMS e_y / RMS
e_y,LQR + peak e_y / peak e_y,LQR) / 2 on the training schedule at the setting's training scales;
lower is better).  Prints a markdown table.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from lstmac import configure_cpu_devices
from lstmac.experiments.tuning import SPACES, tuning_objective

TUNED = "src/lstmac/config/presets/tuned.toml"


def tables_at(rev: str | None) -> dict:
    """tuned.toml at a git revision (None: the working tree's)."""
    if rev is None:
        return tomllib.loads(Path(TUNED).read_text())
    text = subprocess.run(["git", "show", f"{rev}:{TUNED}"], capture_output=True, text=True, check=True).stdout
    return tomllib.loads(text)


def main() -> int:
    configure_cpu_devices()
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before", required=True, help="git revision of the earlier tuned.toml")
    ap.add_argument("--after", default=None, help="git revision of the later one (default: the working tree)")
    ap.add_argument("--plant", default="b747")
    ap.add_argument("--setting", default="limits")
    args = ap.parse_args()
    before = tables_at(args.before).get(args.plant, {}).get(args.setting, {})
    after = tables_at(args.after).get(args.plant, {}).get(args.setting, {})
    print(f"| kind | J before ({args.before}) | J after ({args.after or 'working tree'}) | after / before |")
    print("| --- | --- | --- | --- |")
    t0 = time.perf_counter()
    for kind in SPACES:
        if kind not in before and kind not in after:
            continue
        jb = tuning_objective(kind, before.get(kind, {}), plant=args.plant, setting=args.setting)
        ja = tuning_objective(kind, after.get(kind, {}), plant=args.plant, setting=args.setting)
        print(f"| `{kind}` | {jb:.4f} | {ja:.4f} | {ja / jb:.3f} |", flush=True)
    print(f"\n{args.plant}, {args.setting}; {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
