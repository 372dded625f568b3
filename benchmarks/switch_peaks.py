"""The peak error after each switch of paper-test x 1, per controller, against the measured limit
(`mpc-measured`): a learned row (a shipped model's seeds, the median over them) beside the peers.

    python benchmarks/switch_peaks.py --model b747-real --setting real [--peers l1 eso indi cl-mrac]
        [--out docs/figures/estimates/switch_peaks_real.md]

Every peer runs at the package's tuned values of the setting, `mpc-measured` at the campaigns' horizon
(0.25 s).  It prints the table (and writes it with --out) and the wall time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lstmac.controllers.registry import model_kinds, parse_kind
from lstmac.experiments.benchmark import parse_model_specs
from lstmac.experiments.estimates import peaks_after_switches
from lstmac.store.io import atomic_write_text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, help="a shipped model's name, or [SETTING:]KIND=DIR[,DIR...]")
    p.add_argument("--setting", default="real")
    p.add_argument("--peers", nargs="+", default=["l1", "eso", "indi", "cl-mrac"])
    p.add_argument("--plant", default="b747")
    p.add_argument("--schedule", default="paper-test")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    specs = parse_model_specs([args.model], several=True)
    (key, folders), *_ = specs.items()
    kind = key.rpartition(":")[2]
    learned = next(c for c in parse_kind(kind) if c in model_kinds())
    res = peaks_after_switches(
        [kind, *args.peers, "mpc-measured"],
        plant=args.plant,
        setting=args.setting,
        schedule=args.schedule,
        scale=args.scale,
        models={learned: folders},
    )
    text = res.to_markdown()
    print(text)
    if args.out is not None:
        atomic_write_text(args.out, text)
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
