"""Ship the best learned row of a campaign's run folder as a named model, per setting (``lstmac models``):

    python benchmarks/ship_models.py runs/residual-b747 --plant b747 [--settings limits real]
        [--max-kb 300] [--root src/lstmac/store/shipped] [--command "lstmac compare ..."]

For each setting, the learned row of the lowest median peak e_y on the plant's Monte Carlo case (ties: the
lower median RMS) among those that diverge on no larger share of the runs than the best peer (the peer of
the lowest median peak) and whose models fit ``--max-kb`` (the weights of all its seeds' models together)
is shipped as ``<plant>-<setting>``: its seeds' model folders copied beside the index
(:func:`lstmac.store.shipped.ship`), with the row, the campaign's command and each model's size.  It prints
what it shipped and why.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lstmac.experiments.benchmark_result import BOUNDS, stat_of
from lstmac.experiments.campaign import Campaign
from lstmac.experiments.compare_report import is_learned_row, results
from lstmac.store.runfolder import read_units
from lstmac.store.shipped import ship


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", type=Path, help="a finished `lstmac compare` run folder")
    p.add_argument("--plant", default="b747")
    p.add_argument("--settings", nargs="+", default=None, help="default: the campaign's limits and real")
    p.add_argument("--max-kb", type=float, default=300.0, help="the most kB of weights a shipped row's models take")
    p.add_argument("--root", type=Path, default=None, help="the shipped models' folder (default the package's)")
    p.add_argument(
        "--command",
        default=None,
        help="the training command the index records (default: lstmac compare CAMPAIGN --out FOLDER as run)",
    )
    args = p.parse_args(argv)
    manifest, _ = read_units(args.folder, "compare")
    if not manifest.get("complete"):
        raise SystemExit(f"{args.folder} holds an unfinished campaign: finish it (--resume) before shipping from it")
    campaign = Campaign.model_validate(manifest["identity"])
    meta = json.loads((args.folder / "run.json").read_text())
    models = meta["models"].get(args.plant, {})
    mc = next((c for c in campaign.case if c.plant == args.plant and c.random), None)
    if mc is None:
        raise SystemExit(f"the campaign has no Monte Carlo case of {args.plant}: nothing to choose the best row by")
    command = args.command or f"lstmac compare {meta['campaign']} --out {args.folder}"
    settings = args.settings or [s for s in campaign.settings if s != "ideal"]
    for setting in settings:
        res = results(args.folder / mc.name).get(setting)
        rows = {r["controller"]: r for r in (res.summary() if res is not None else [])}
        peers = [r for k, r in rows.items() if not is_learned_row(k) and k not in BOUNDS]
        best = min(peers, key=lambda r: stat_of(r, "peak_e_y")) if peers else None
        worst_share = best["diverged"] / best["runs"] if best else 1.0
        if best is not None:
            print(f"{setting}: the best peer {best['controller']} diverged on {best['diverged']}/{best['runs']}")
        fits = []
        for label, dirs in models.get(setting, {}).items():
            kb = sum((Path(d) / "weights.eqx").stat().st_size for d in dirs) / 1000.0
            print(f"{setting}: {label}: {len(dirs)} model(s), {kb:.0f} kB", end="")
            if label not in rows:
                print(", not in the Monte Carlo table")
                continue
            r = rows[label]
            share = r["diverged"] / r["runs"]
            print(f", median peak {stat_of(r, 'peak_e_y'):.4g}, RMS {stat_of(r, 'rms_e_y'):.4g}, diverged {share:.1%}")
            if kb <= args.max_kb and share <= worst_share:
                fits.append((stat_of(r, "peak_e_y"), stat_of(r, "rms_e_y"), label, dirs))
        if not fits:
            print(f"{setting}: no learned row fits {args.max_kb:g} kB and the best peer's divergences: nothing shipped")
            continue
        _, _, label, dirs = min(fits)
        name = f"{args.plant}-{setting}"
        shipped = ship(
            name,
            kind=label.split(" (")[0],
            plant=args.plant,
            setting=setting,
            row=label,
            command=command,
            folders=dirs,
            root=args.root,
        )
        print(f"shipped {name}: {label}, {len(shipped.folders)} seed(s), fingerprint {shipped.fingerprint[:12]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
