"""Where a campaign row's time goes: each unit's wall seconds and, of them, tracing, lowering and XLA
compile (or the read from the compilation cache), one unit after the other in one process:

    python benchmarks/compile_share.py campaigns/peers.toml --cases b747-small b747-large \\
        --settings limits --rows ann cl-mrac l1 indi mpc-measured [--cache DIR]

With ``--cache`` the process keeps its compiled loops in DIR (as ``lstmac compare`` does in
``OUT/jax-cache``), so a later case of the same shapes reads them back; without it every unit compiles.
"""

from __future__ import annotations

import argparse
import time

from lstmac import compile_clock, configure_cpu_devices, enable_compilation_cache


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("campaign")
    ap.add_argument("--cases", nargs="+", required=True)
    ap.add_argument("--settings", nargs="+", required=True)
    ap.add_argument("--rows", nargs="+", required=True, help="peers or bounds of the campaign")
    ap.add_argument("--cache", help="a compilation cache folder (default: none)")
    args = ap.parse_args()
    configure_cpu_devices()
    if args.cache:
        enable_compilation_cache(args.cache)
    from lstmac.experiments.campaign import identity, load_campaign
    from lstmac.experiments.compare import unit_row

    campaign, _ = load_campaign(args.campaign)
    data = identity(campaign)
    print("| case | setting | row | wall s | tracing s | lowering s | XLA compile s | saved by the cache s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    t_all = time.perf_counter()
    for case in args.cases:
        for setting in args.settings:
            for row in args.rows:
                before, t0 = compile_clock(), time.perf_counter()
                unit_row(data, case, setting, row, {})
                wall, after = time.perf_counter() - t0, compile_clock()
                d = {k: after[k] - before.get(k, 0.0) for k in after}
                print(
                    f"| {case} | {setting} | {row} | {wall:.1f} | {d['trace']:.1f} | {d['lower']:.1f} | "
                    f"{d['compile']:.1f} | {d['saved']:.1f} |",
                    flush=True,
                )
    print(f"{time.perf_counter() - t_all:.0f} s in all")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
