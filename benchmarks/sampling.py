"""Every peer at its tuned values, and the references, in both samplings :

    python benchmarks/sampling.py [--plant b747] [--setting limits] [--out runs/sampling]

On the plant's test schedule (b747 paper-test x 1, 0-60 s; wing rock wing-rock-test x 0.5, 0-110 s)
each controller runs with ``[simulation] sampling = "stage"`` (its law evaluated at every solver
stage, the ideal and limits settings' default) and ``"step"`` (its command computed once per step
from the sample at t_k and held: a digital flight computer, the real setting's default).  The
table gives peak and RMS e_y in each, and each against ``oracle-measured`` and ``mpc-measured`` of
the same sampling.  The measured limit is exact for ``"step"``: there a controller below
``oracle-measured`` reads information it must not have; the ``"stage"`` column says how far below
it a stage-evaluated law reaches.  Writes OUT/sampling_<plant>_<setting>.md and .json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from lstmac.config.assembly import build
from lstmac.core.metrics import RAD2DEG
from lstmac.core.plant import get_plant
from lstmac.core.uncertainty import get_uncertainty
from lstmac.experiments.benchmark import tuned_tables
from lstmac.experiments.campaign import CASE_DURATION, bound_values
from lstmac.experiments.common import fmt, markdown_table
from lstmac.experiments.setup import controller_config
from lstmac.store.io import atomic_write_text

PEERS = ["baseline", "ann", "mrac", "cl-mrac", "l1", "deep-mrac", "lb-lstm", "indi", "eso", "kf-dob"]
BOUNDS = ["oracle", "oracle-measured", "mpc", "mpc-measured"]
TEST = {"b747": ("paper-test", 1.0), "wing-rock": ("wing-rock-test", 0.5)}


def run(plant: str, kind: str, setting: str, sampling: str, tuned: dict) -> dict[str, float]:
    cfg = controller_config(plant, kind, setting, tuned=tuned)
    cfg.simulation.sampling = sampling
    exp = build(cfg)
    pl = get_plant(plant)
    sched, scale = TEST[plant]
    unc = get_uncertainty(sched, pl.state_names, scale=scale, m=pl.m)
    t0 = time.perf_counter()
    res = exp.simulator.run(unc, duration=CASE_DURATION[plant])
    e = np.asarray(res["x"]) - np.asarray(res["x_m"])
    out = int(np.argmax(np.abs(pl.C_p[:, 0])))
    conv = RAD2DEG if pl.state_units[out].startswith("rad") else 1.0
    y = e[:, out] * conv
    return {"peak": float(np.max(np.abs(y))), "rms": float(np.sqrt(np.mean(y**2))), "seconds": time.perf_counter() - t0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--plant", default="b747", choices=sorted(TEST))
    ap.add_argument("--setting", default="limits", choices=["ideal", "limits", "real"])
    ap.add_argument("--out", type=Path, default=Path("runs/sampling"))
    ap.add_argument("--controllers", nargs="+", default=PEERS + BOUNDS)
    args = ap.parse_args()
    tuned = {**tuned_tables(args.plant, args.setting, None), **bound_values(args.plant)}
    rows: dict[str, dict[str, dict[str, float]]] = {}
    t0 = time.perf_counter()
    for kind in args.controllers:
        rows[kind] = {s: run(args.plant, kind, args.setting, s, tuned) for s in ("stage", "step")}
        print(
            f"{kind}: " + "; ".join(f"{s} peak {v['peak']:.4f} RMS {v['rms']:.4f}" for s, v in rows[kind].items()),
            flush=True,
        )
    lim = {s: (rows.get("oracle-measured", {}).get(s), rows.get("mpc-measured", {}).get(s)) for s in ("stage", "step")}

    def x(v: dict, ref: dict | None, key: str) -> str:
        return "" if ref is None else f" [{fmt(v[key] / ref[key], 3)}]"

    table = []
    for kind, per in rows.items():
        row = [f"`{kind}`"]
        for s in ("stage", "step"):
            om, mm = lim[s]
            row += [
                fmt(per[s]["peak"], 4) + x(per[s], om, "peak") + x(per[s], mm, "peak"),
                fmt(per[s]["rms"], 4) + x(per[s], mm, "rms"),
            ]
        table.append(row)
    pl = get_plant(args.plant)
    sched, scale = TEST[args.plant]
    unit = "deg/s" if args.plant == "b747" else "deg"
    lines = [
        f"# Both samplings: {args.plant}, {sched} x {scale:g}, {args.setting} (e_{pl.output_names[0]} in {unit})",
        "",
        f"`python benchmarks/sampling.py --plant {args.plant} --setting {args.setting}`, "
        f"{time.perf_counter() - t0:.0f} s. Peak [x oracle-measured, x mpc-measured] and RMS [x mpc-measured] "
        "of the same sampling; every peer at its tuned values (tuned.toml).",
        "",
        *markdown_table(["controller", "stage: peak", "stage: RMS", "step: peak", "step: RMS"], table),
        "",
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"sampling_{args.plant}_{args.setting}"
    atomic_write_text(stem.with_suffix(".md"), "\n".join(lines))
    atomic_write_text(stem.with_suffix(".json"), json.dumps(rows, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
