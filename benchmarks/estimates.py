"""The estimate of f after the three largest switches of paper-test x 1 in the real setting: a learned
compensator against ``indi`` and L1 (docs/training.md, The compensator's inputs):

    python benchmarks/estimates.py --model lstm=runs/residual/models/.../seed-0/model --out docs/figures/estimates

Every controller runs at the package's tuned values of the setting; the learned one from its model folder
(``--model KIND=DIR`` with ``--controller`` its kind, default ``lstm``, the compensator alone over the LQR;
or ``--model NAME``, a shipped model).  It writes OUT/estimates.png and OUT/estimates.md (the time each
estimate takes to cover half of each jump) and prints the wall time.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from lstmac.experiments.benchmark import parse_model_specs
from lstmac.experiments.estimates import estimates_after_switches
from lstmac.store.io import atomic_write_text


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, help="KIND=DIR (a model folder) or a shipped model's name")
    p.add_argument("--controller", default="lstm", help="the learned controller's kind (default lstm)")
    p.add_argument("--peers", nargs="+", default=["indi", "l1"], help="the peers beside it (default indi l1)")
    p.add_argument("--plant", default="b747")
    p.add_argument("--setting", default="real")
    p.add_argument("--schedule", default="paper-test")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    specs = parse_model_specs([args.model], several=True)
    models = {k.rpartition(":")[2]: v[0] for k, v in specs.items()}
    res = estimates_after_switches(
        [args.controller, *args.peers],
        plant=args.plant,
        setting=args.setting,
        schedule=args.schedule,
        scale=args.scale,
        models=models,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    res.plot(args.out / "estimates.png")
    atomic_write_text(args.out / "estimates.md", res.to_markdown())
    print(res.to_markdown())
    print(f"wrote {args.out / 'estimates.png'} and estimates.md in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
