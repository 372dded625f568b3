"""The benchmark's references with perfect knowledge, measured (issue 18):

    python benchmarks/references.py --out runs/references [--mc 20] [--quick] [--workers N | --scheduler ADDRESS]

For b747 paper-test x 1 (and x 0.1) and wing-rock-test under the limits (in the stage and the step
sampling: ``b747-limits`` and ``b747-limits-step``), and paper-test x 1 in the ideal and real settings,
it runs the perfect-knowledge canceller (``oracle``) and the same told of each switch one sample late
(``oracle-measured``), the bound on the information (``mpc``, receding horizon with a perfect model)
for several horizons and the limit a measuring controller can reach (``mpc-measured``, the same told
one sample late), and the clairvoyant optimum for RMS e_y and for peak e_y, with
* each clairvoyant optimum's verification in the plain loop and its compute time;
* the peak certificates of ``mpc``, ``mpc-measured`` (told late: its first command after each switch
  fixed) and of the cancellers: from the state at each switch, the least peak any input could reach
  before the next switch, the switches where the canceller runs into the actuator's limits listed
  apart (there the authority, not the information, decides the peak);
* on ``--mc`` random schedules of the Monte Carlo generator's test split (a stated subset: the
  clairvoyant costs about 20 s per 60 s run on 2 cores), the three references as a benchmark
  table (medians, 90th percentiles, ratios to ``mpc`` and ``clairvoyant``).

It writes OUT/references.md (every table) and OUT/references.json, and prints the wall time.
"""

from __future__ import annotations

import argparse
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import jax
import numpy as np

from lstmac import ConfigError, Simulator, get_uncertainty
from lstmac.bounds.certificates import authority_bound, peak_certificates
from lstmac.bounds.clairvoyant import Clairvoyant
from lstmac.bounds.mpc import MPC, MeasuredMPC
from lstmac.bounds.oracle import MeasuredOracle
from lstmac.config.assembly import build
from lstmac.controllers import Oracle
from lstmac.controllers.registry import build_component
from lstmac.core.component import BuildContext
from lstmac.core.metrics import shown
from lstmac.experiments.benchmark import run_benchmark
from lstmac.experiments.cluster import Cluster
from lstmac.experiments.common import markdown_table
from lstmac.experiments.setup import controller_config, run_metrics
from lstmac.store.io import atomic_write_text, run_metadata, write_json


def one_case(
    plant: str,
    schedule: str,
    scale: float,
    setting: str,
    duration: float,
    horizons: list[float],
    certify: float | None,
    laws: tuple[str, ...] = ("held", "canceller"),
    sampling: str | None = None,
    clairvoyant: bool = True,
) -> dict:
    base = build(controller_config(plant, "baseline", setting))  # the benchmark's experiment of the plant
    design, ref, act, sens = base.design, base.reference, base.actuator, base.simulator.sensors
    sampling = sampling or base.simulator.sampling
    unc = get_uncertainty(schedule, design.plant.state_names, scale=scale, m=design.plant.m)
    rows, certs = [], {}
    bound: dict[int, bool] = {}  # the switches where the canceller runs into the limits
    cases = [
        ("oracle (canceller)", [Oracle()], None),
        ("oracle-measured (told 1 sample late)", [MeasuredOracle(1)], None),
    ]
    if setting == "limits":
        # what measuring reaches: told two samples late, and the one-step residual of the nominal model
        build_ctx = BuildContext(design, 0.01, design.plant.limits)
        cases += [
            ("oracle-measured (told 2 samples late)", [MeasuredOracle(2)], None),
            ("indi, no filter (the one-step residual)", [build_component("indi", {"filter": False}, build_ctx)], None),
            ("eso, bandwidth 300 rad/s", [build_component("eso", {"bandwidth": 300.0}, build_ctx)], None),
        ]
    cases += [(f"mpc, horizon {h:g} s", [MPC(design, horizon=h)], h) for h in horizons]
    cases += [
        (f"mpc-measured, horizon {h:g} s", [MeasuredMPC(design, horizon=h)], h)
        for h in horizons
        if h == certify or certify is None and h == horizons[0]
    ]
    if clairvoyant:
        cases += [
            ("clairvoyant, RMS optimum", [Clairvoyant(design, laws=list(laws))], None),
            ("clairvoyant, peak optimum", [Clairvoyant(design, objective="peak", laws=list(laws))], None),
        ]
    for name, comps, h in cases:
        sim = Simulator(design, comps, actuator=act, reference=ref, sensors=sens, sampling=sampling)
        t0 = time.perf_counter()
        try:
            rec, _ = sim.rollout(unc, duration=duration)
        except ConfigError as exc:  # reported, not hidden: the table says why the row is missing
            rows.append({"controller": name, "failed": str(exc), "seconds": time.perf_counter() - t0})
            print(f"  {plant} {schedule} x {scale:g} {setting}: {name}: not computed: {exc}", flush=True)
            continue
        secs = time.perf_counter() - t0
        met = {k: float(v[0]) for k, v in run_metrics(rec, np.array([-1]), design=design, dt=sim.dt).items()}
        row = {"controller": name, "seconds": secs, **met}
        if sim.plan_reports:
            rep = sim.plan_reports[0]
            row.update(
                {
                    "verified": rep["verified"],
                    "error_mismatch_relative": rep["error_mismatch_relative"],
                    "rate_excess": rep["rate_excess"],
                    "iterations": len(rep["history"]) - 1,
                    "solver_seconds": rep["solver_seconds"],
                    "law": rep.get("law", "held"),
                    "families": rep.get("families", {}),
                }
            )
        rows.append(row)
        print(
            f"  {plant} {schedule} x {scale:g} {setting}: {name}: peak {met[shown('peak_e_y', met)]:.4f}, RMS "
            f"{met[shown('rms_e_y', met)]:.4f}, {secs:.1f} s",
            flush=True,
        )
        if name.startswith("oracle (") and setting != "ideal":
            bound = authority_bound(rec, unc, duration=duration, dt=sim.dt)
        if setting != "real" and (
            h == certify or name.startswith("oracle (") or name.startswith("oracle-measured (told 1")
        ):
            late = 1 if "measured" in name else 0
            certs[name] = [
                c.__dict__ | {"ratio": c.ratio, "authority": bound.get(c.segment, False)}
                for c in peak_certificates(sim, unc, rec, duration=duration, late=late)
            ]
    return {
        "plant": plant,
        "schedule": f"{schedule} x {scale:g}",
        "setting": setting,
        "sampling": sampling,
        "duration": duration,
        "rows": rows,
        "certificates": certs,
    }


def case_markdown(case: dict) -> list[str]:
    lines = [
        f"### {case['plant']}, {case['schedule']}, {case['setting']}, {case.get('sampling', 'stage')} sampling "
        f"(0-{case['duration']:g} s)",
        "",
    ]
    head = [
        "controller",
        "peak e_y",
        "RMS e_y",
        "peak e_alpha/phi",
        "TV u",
        "rate-saturated",
        "seconds",
        "verified (error mismatch / peak)",
    ]
    first = case["rows"][0]
    names = [k for k in first if k.startswith("peak_e_") and not k.startswith("peak_e_y") and not k.endswith("_deg")]
    state = [shown(k, first) for k in names]
    body = []
    for r in case["rows"]:
        if "failed" in r:
            body.append([r["controller"], "not computed", "", "", "", "", f"{r['seconds']:.1f}", r["failed"]])
            continue
        ver = (
            ""
            if "verified" not in r
            else (
                f"yes ({r['error_mismatch_relative']:.1e}), {r['iterations']} iterations, law {r.get('law', 'held')}"
                + "".join(f"; {k} {v:.3g}" for k, v in r.get("families", {}).items())
            )
        )
        body.append(
            [
                r["controller"],
                f"{r[shown('peak_e_y', r)]:.4f}",
                f"{r[shown('rms_e_y', r)]:.4f}",
                f"{r[state[0]]:.4f}" if state else "",
                f"{r[shown('total_variation_u', r)]:.1f}",
                f"{r['frac_rate_sat']:.3f}",
                f"{r['seconds']:.1f}",
                ver,
            ]
        )
    lines += markdown_table(head, body) + [""]
    for name, certs in case["certificates"].items():
        told = " (its first command after each switch fixed: told one sample late)" if "measured" in name else ""
        lines += [f"Peak after each switch, `{name}` against the least peak from its state there{told}:", ""]
        for bound, what in (
            (False, "switches where the canceller stays inside the limits"),
            (
                True,
                "switches where the rate or the position limit binds for the canceller "
                "(the authority decides the peak)",
            ),
        ):
            part = [c for c in certs if bool(c.get("authority", False)) == bound]
            if not part:
                continue
            lines += [f"*{what}*:", ""]
            lines += markdown_table(
                ["segment", "from (s)", "f", "peak", "least peak", "ratio", "seconds"],
                [
                    [
                        str(c["segment"]),
                        f"{c['start']:g}",
                        f"`{c['label']}`",
                        f"{c['peak']:.4f}",
                        f"{c['minimum']:.4f}",
                        f"{c['ratio']:.3f}",
                        f"{c['seconds']:.1f}",
                    ]
                    for c in part
                ],
            )
            lines.append("")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--mc", type=int, default=10, help="random schedules of the test split (default 10)")
    ap.add_argument("--quick", action="store_true", help="10 s runs, one horizon, 3 schedules (a smoke test)")
    ap.add_argument("--horizons", default="0.1,0.25,0.5", help="mpc horizons in seconds on paper-test x 1 (limits)")
    ap.add_argument(
        "--cases",
        default="b747-limits,b747-limits-step,b747-small,b747-ideal,b747-real,wing-rock,mc",
        help="comma-separated cases (default all)",
    )
    ap.add_argument(
        "--no-clairvoyant",
        action="store_true",
        help="leave the clairvoyant optima out of the fixed cases (100-200 s per run here)",
    )
    ap.add_argument("--scheduler", help="run the Monte Carlo references on this Dask scheduler (tcp://HOST:PORT)")
    ap.add_argument("--workers", type=int, help="run the Monte Carlo references on a local cluster of N workers")
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    dur = 10.0 if args.quick else 60.0
    horizons = [0.25] if args.quick else [float(h) for h in args.horizons.split(",")]
    chosen = args.cases.split(",")
    cv = not args.no_clairvoyant
    plan = {
        "b747-limits": lambda: one_case("b747", "paper-test", 1.0, "limits", dur, horizons, 0.25, clairvoyant=cv),
        "b747-limits-step": lambda: one_case(
            "b747", "paper-test", 1.0, "limits", dur, [0.25], 0.25, sampling="step", clairvoyant=cv
        ),
        "b747-small": lambda: one_case("b747", "paper-test", 0.1, "limits", dur, [0.25], 0.25, clairvoyant=cv),
        "b747-ideal": lambda: one_case("b747", "paper-test", 1.0, "ideal", dur, [0.25], None, clairvoyant=cv),
        "b747-real": lambda: one_case("b747", "paper-test", 1.0, "real", dur, [0.25], None, clairvoyant=cv),
        # x 0.5: at x 1 the canceller itself saturates the aileron (peak e_phi 2.2 deg), x 0.5 it holds; the
        # plant is unstable without its baseline, so the clairvoyant optimises the input over the baseline's
        "wing-rock": lambda: one_case(
            "wing-rock",
            "wing-rock-test",
            0.5,
            "limits",
            20.0 if args.quick else 110.0,
            [0.25],
            0.25,
            laws=("baseline", "canceller"),
            clairvoyant=cv,
        ),
    }
    unknown = [c for c in chosen if c not in (*plan, "mc")]
    if unknown:
        raise SystemExit(f"unknown case(s) {', '.join(unknown)}; known: {', '.join((*plan, 'mc'))}")
    args.out.mkdir(parents=True, exist_ok=True)
    cases = []
    for c in chosen:
        if c in plan:
            cases.append(plan[c]())
            jax.clear_caches()  # no later case reuses this one's compiled loops
            write_json(args.out / "references_partial.json", {"cases": cases, "meta": run_metadata()})
    n_mc = 3 if args.quick else args.mc
    lines = [
        "# The references with perfect knowledge",
        "",
        f"`python benchmarks/references.py --out {args.out} --cases {args.cases} --horizons {args.horizons} "
        f"--mc {args.mc}{' --quick' if args.quick else ''}{' --no-clairvoyant' if args.no_clairvoyant else ''}`",
        "",
        "Errors in deg/s (b747: q) and deg (wing rock: phi); TV u in deg.",
        "",
    ]
    for case in cases:
        lines += case_markdown(case)
    mc = None
    if "mc" in chosen:
        t0 = time.perf_counter()
        where = Cluster(args.scheduler, workers=args.workers) if args.scheduler or args.workers else nullcontext()
        with where as cluster:
            mc = run_benchmark(
                controllers=["oracle", "oracle-measured", "mpc", "mpc-measured", "clairvoyant"],
                setting="limits",
                n=n_mc,
                duration=dur,
                tuned={"mpc": {"mpc": {"horizon": 0.25}}, "mpc-measured": {"mpc-measured": {"horizon": 0.25}}},
                cluster=cluster,
                on_chunk=lambda k, i, n: print(f"  Monte Carlo {k}: {i}/{n} chunks", flush=True),
            )
        mc_seconds = time.perf_counter() - t0
        lines += [
            f"### Monte Carlo, {n_mc} schedules of the test split (limits)",
            "",
            f"The first {n_mc} of the 200 schedules of `lstmac benchmark` (a subset: the clairvoyant costs "
            f"about 20 s per run here); {mc_seconds:.0f} s for the three references.",
            "",
            mc.table_markdown(),
            "",
        ]
    lines += [f"Wall-clock {time.perf_counter() - t_all:.0f} s on this machine.", ""]
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "references.md", "\n".join(lines))
    write_json(
        args.out / "references.json",
        {
            "cases": cases,
            "monte_carlo": None if mc is None else mc.to_dict(),
            "meta": run_metadata(),
            "seconds": time.perf_counter() - t_all,
        },
    )
    print(f"wrote {args.out}/references.md in {time.perf_counter() - t_all:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
