"""Every controller against every other: the comparison of docs/benchmark.md (issue 10).

    python benchmarks/peers.py --out runs/peers \
        --model b747:ideal:lstm=runs/paper/train/seed-0/model \
        --model b747:limits:lstm=runs/paper/train_rate_info/seed-0/model \
        --model b747:real:lstm=runs/paper/train_rate_info/seed-0/model \
        --model b747:*:gru=runs/gru/model --model wing-rock:*:lstm=runs/wr-lstm/model

It runs, with the tuned values of lstmac/experiments/tuned.toml (``lstmac tune``):

1. the ANN's F = G sweep on paper-test x 1, ideal and limits (where oscillation starts and
   where the loop goes unstable);
2. every controller on b747 paper-test x 0.1 and x 1, on N random schedules (the Monte Carlo
   benchmark) and on wing-rock-test, each in the ideal, limits and real settings;
3. L1 swept over its filter bandwidth on paper-test x 1, to read the best LSTM-based
   controller against L1 at the same peak |du/dt|, both against the perfect-knowledge floor.

and writes OUT/report.md with every table, OUT/<case>/ with each benchmark's files, and
OUT/summary.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path


from lstmac._jax import configure_cpu_devices
from lstmac.io import atomic_write_text, run_metadata, write_json
from lstmac.comparison_settings import SETTINGS
from lstmac.studies.benchmark import BenchmarkResult, run_benchmark, save_benchmark, tuned_tables
from lstmac.studies.tuning import gain_sweep
from lstmac.uncertainty import get_uncertainty

PEERS = ["baseline", "ann", "mrac", "cl-mrac", "l1", "deep-mrac", "lb-lstm", "oracle"]


def models_for(specs: list[str], plant: str, setting: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for spec in specs:
        where, sep, path = spec.partition("=")
        if not sep or where.count(":") != 2 or not path:
            raise SystemExit(f"--model takes PLANT:SETTING:KIND=DIR, got {spec!r}")
        p, s, kind = where.split(":")
        if p == plant and s in ("*", setting):
            out[kind] = spec.split("=", 1)[1]
    return out


def l1_at_effort(plant: str, setting: str, target_dudt: float, omegas: list[float], schedule: str,
                 scale: float) -> dict:
    """L1 swept over omega on one schedule; its peak error interpolated at a peak |du/dt|."""
    from lstmac.plant import get_plant

    pl = get_plant(plant)
    unc = get_uncertainty(schedule, pl.state_names, scale=scale, m=pl.m)
    pts = []
    for om in omegas:
        res = run_benchmark(plant=plant, controllers=["l1"], setting=setting, schedules=[unc],
                            schedule_name=f"{schedule} x {scale:g}", tuned={"l1": {"l1": {"omega": om}}})
        row = res.summary()[0]
        pts.append({"omega": om, "peak_dudt": row["peak_dudt_median"], "peak_e_y": row["peak_e_y_median"],
                    "rms_e_y": row["rms_e_y_median"]})
    return {"points": pts, "target_dudt": target_dudt, "l1_peak_at_target": l1_best_within(pts, target_dudt)}


def l1_best_within(points: list[dict], target_dudt: float) -> float | None:
    """The lowest L1 peak error among the bandwidths whose peak |du/dt| is within the target's (+1 %)."""
    ok = [p["peak_e_y"] for p in points if p["peak_e_y"] is not None and p["peak_dudt"] is not None
          and math.isfinite(p["peak_e_y"]) and p["peak_dudt"] <= target_dudt * 1.01]
    return min(ok) if ok else None


def render(out: Path) -> Path:
    """OUT/report.md (and each case's report) from the saved results: no computation."""
    from lstmac.studies.benchmark import BenchmarkResult
    from lstmac.studies.tuning import GainSweep

    summary = json.loads((out / "summary.json").read_text())
    lines = ["# lstmac: every controller on the same benchmark", ""]
    for setting in ("ideal", "limits"):
        sw = summary["cases"].get(f"sweep_{setting}")
        if sw:
            gs = GainSweep(sw["rates"], sw["rows"], sw["setting"], sw["schedule"], sw["oscillation_threshold"])
            lines += [f"## ANN high-gain sweep ({setting})", "", gs.to_markdown(), ""]
    for case in CASES:
        files = sorted((out / case).glob("benchmark_*.json"))
        if not files:
            continue
        per = {}
        for f in files:
            res = BenchmarkResult.from_dict(json.loads(f.read_text()))
            per[res.setting] = res
        ordered = [per[s] for s in SETTINGS if s in per]
        save_benchmark(ordered, out / case, run_json=False)
        lines += [f"## {case}: {ordered[0].plant}, {ordered[0].schedule}", ""]
        lines += compact_table(ordered) + [""]
        for res in ordered:
            t = sum(c.seconds for c in res.controllers)
            lines += [f"### {res.setting} ({res.n} run(s) per controller, {t:.0f} s)", "", res.table_markdown(), ""]
    effort = [(s, summary["cases"][f"l1_effort_{s}"]) for s in SETTINGS if f"l1_effort_{s}" in summary["cases"]]
    if effort:
        lines += ["## The best LSTM-based controller against L1 at the same peak |du/dt| (b747 paper-test x 1)", ""]
        large = {}
        for f in sorted((out / "b747-large").glob("benchmark_*.json")):
            res = BenchmarkResult.from_dict(json.loads(f.read_text()))
            large[res.setting] = res.summary()
        for setting, eff in effort:
            rows = large.get(setting, [])
            lstm_rows = [r for r in rows if r["controller"].startswith("ann+")]
            oracle = next((r for r in rows if r["controller"] == "oracle"), None)
            if lstm_rows and oracle is not None:
                best = min(lstm_rows, key=lambda r: r["peak_e_y_median"])
                lines.append(effort_text(setting, best, oracle, eff))
        lines.append("")
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def compact_table(results: list) -> list[str]:
    """One row per controller: median peak error (x the oracle) and median peak |du/dt|, per setting."""
    from lstmac.studies.benchmark import fmt, markdown_table

    names = list(dict.fromkeys(c.kind for r in results for c in r.controllers))
    header = ["controller"] + [f"{r.setting}: peak e_{r.output} ({r.units['y']}) [x oracle] @ peak du/dt "
                               f"({r.units['u']}/s), diverged" for r in results]
    rows = []
    for name in names:
        row = [f"`{name}`"]
        for r in results:
            srow = next((x for x in r.summary() if x["controller"] == name), None)
            if srow is None:
                row.append("")
                continue
            ratio = srow.get("peak_e_y_x_oracle")
            row.append(f"{fmt(srow['peak_e_y_median'])}" + (f" [{fmt(ratio, 2)}]" if ratio is not None else "")
                       + f" @ {fmt(srow['peak_dudt_median'], 1)}, {srow['diverged']}/{srow['runs']}")
        rows.append(row)
    return markdown_table(header, rows)


CASES = ("b747-small", "b747-large", "b747-random", "wing-rock", "wing-rock-random")


def effort_text(setting: str, best: dict, oracle: dict, eff: dict) -> str:
    """The sentence on the best LSTM-based controller against L1 at the same peak |du/dt|."""
    l1p = l1_best_within(eff["points"], eff["target_dudt"])
    o = oracle["peak_e_y_median"]
    text = (f"- {setting}: `{best['controller']}` peak e_y {best['peak_e_y_median']:.3f} at peak |du/dt| "
            f"{best['peak_dudt_median']:.1f}" + (f" ({best['peak_e_y_median'] / o:.2f}x the oracle's {o:.3f}); "
                                                 if o > 1e-9 else " (the oracle is exact here); "))
    if l1p is None:
        text += "no L1 bandwidth stays within that peak |du/dt|"
    else:
        verdict = "the LSTM-based controller is lower" if best["peak_e_y_median"] < l1p else "L1 is lower"
        ratio = f" ({l1p / o:.2f}x the oracle)" if o > 1e-9 else ""
        text += (f"the best L1 within the same peak |du/dt| (over its bandwidths): {l1p:.3f}{ratio}; {verdict} by "
                 f"{abs(best['peak_e_y_median'] - l1p) / max(l1p, best['peak_e_y_median']) * 100:.0f} %.")
    def show(x: float | None, d: int) -> str:
        return "diverged" if x is None or not math.isfinite(x) else f"{x:.{d}f}"

    return text + "\n  L1 sweep: " + "; ".join(f"omega {p['omega']:g}: peak |du/dt| {show(p['peak_dudt'], 1)}, "
                                               f"peak e_y {show(p['peak_e_y'], 3)}" for p in eff["points"])


def main() -> int:
    configure_cpu_devices()
    import matplotlib

    matplotlib.use("Agg")
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--model", action="append", default=[], help="PLANT:SETTING:KIND=DIR (SETTING may be *)")
    ap.add_argument("--n", type=int, default=200, help="random schedules of the Monte Carlo benchmark (default 200)")
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS))
    ap.add_argument("--cases", nargs="+", default=["sweep", "b747-small", "b747-large", "b747-random", "wing-rock",
                                                    "wing-rock-random", "l1-effort"])
    ap.add_argument("--render-only", action="store_true", help="rebuild the reports from OUT's saved results")
    ap.add_argument("--update", nargs="+", metavar="KIND",
                    help="run only these controllers and replace their rows in OUT's saved results")
    args = ap.parse_args()
    out = args.out
    if args.render_only:
        print(f"wrote {render(out)}")
        return 0
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"cases": {}, "timings": {}}
    if (out / "summary.json").exists():       # earlier runs into OUT: their cases are kept
        summary = json.loads((out / "summary.json").read_text())
    t_all = time.perf_counter()

    if "sweep" in args.cases:
        for setting in ("ideal", "limits"):
            t0 = time.perf_counter()
            sw = gain_sweep(setting=setting)
            summary["cases"][f"sweep_{setting}"] = sw.to_dict()
            print(sw.to_markdown(), flush=True)
            summary["timings"][f"sweep_{setting}"] = time.perf_counter() - t0

    cases = {
        "b747-small": ("b747", "paper-test", 0.1, 1),
        "b747-large": ("b747", "paper-test", 1.0, 1),
        "b747-random": ("b747", "random", None, args.n),
        "wing-rock": ("wing-rock", "wing-rock-test", 1.0, 1),
        "wing-rock-random": ("wing-rock", "random", None, max(1, args.n // 2)),
    }
    results: dict[str, dict[str, BenchmarkResult]] = {}
    for case, (plant, sched, scale, n) in cases.items():
        if case not in args.cases:
            continue
        per: dict[str, BenchmarkResult] = {}
        for setting in args.settings:
            models = models_for(args.model, plant, setting)
            ctrls = list(PEERS)
            for kind in ("lstm", "gru"):
                if kind in models:
                    ctrls.insert(2, f"ann+{kind}")
            saved = out / case / f"benchmark_{plant}_{setting}.json"
            if args.update:
                ctrls = [c for c in ctrls if c in args.update]
            t0 = time.perf_counter()
            if sched == "random":
                res = run_benchmark(plant=plant, controllers=ctrls, setting=setting, n=n, seed=0,
                                    tuned=tuned_tables(plant, setting), models=models,
                                    progress=lambda k, i, t: print(f"  {case} {setting} {k}", flush=True))
            else:
                from lstmac.plant import get_plant

                pl = get_plant(plant)
                unc = get_uncertainty(sched, pl.state_names, scale=scale, m=pl.m)
                dur = 60.0 if plant == "b747" else 110.0
                res = run_benchmark(plant=plant, controllers=ctrls, setting=setting, schedules=[unc] * n,
                                    schedule_name=f"{sched} x {scale:g}", duration=dur,
                                    tuned=tuned_tables(plant, setting), models=models,
                                    progress=lambda k, i, t: print(f"  {case} {setting} {k}", flush=True))
            summary["timings"][f"{case}_{setting}"] = time.perf_counter() - t0
            if args.update and saved.exists():       # merge the new rows into the saved result
                old = BenchmarkResult.from_dict(json.loads(saved.read_text()))
                kinds = [c.kind for c in old.controllers]
                for c in res.controllers:
                    if c.kind in kinds:
                        old.controllers[kinds.index(c.kind)] = c
                    else:
                        old.controllers.insert(max(len(old.controllers) - 1, 0), c)
                res = old
            per[setting] = res
            print(res.table_markdown(), flush=True)
        save_benchmark(list(per.values()), out / case)
        results[case] = per
        summary["cases"][case] = {s: r.summary() for s, r in per.items()}
        write_json(out / "summary.json", summary)

    if "l1-effort" in args.cases and "b747-large" not in results and (out / "b747-large").exists():
        results["b747-large"] = {}
        for f in sorted((out / "b747-large").glob("benchmark_*.json")):
            res = BenchmarkResult.from_dict(json.loads(f.read_text()))
            results["b747-large"][res.setting] = res
    if "l1-effort" in args.cases and "b747-large" in results:
        for setting, res in results["b747-large"].items():
            lstm_rows = [r for r in res.summary() if r["controller"].startswith("ann+")]
            if not lstm_rows:
                continue
            best = min(lstm_rows, key=lambda r: r["peak_e_y_median"])
            oracle = next((r for r in res.summary() if r["controller"] == "oracle"), None)
            if oracle is None:
                continue
            eff = l1_at_effort("b747", setting, best["peak_dudt_median"], [1, 2, 3, 5, 7, 10, 15, 20, 30, 50, 70, 100],
                               "paper-test", 1.0)
            summary["cases"][f"l1_effort_{setting}"] = eff
            text = effort_text(setting, best, oracle, eff)
            print(text, flush=True)
    summary["timings"]["total_s"] = time.perf_counter() - t_all
    write_json(out / "summary.json", summary)
    render(out)
    write_json(out / "run.json", run_metadata(seed=0, models=args.model, n=args.n, total_s=summary["timings"]["total_s"]))
    print(f"wrote {out / 'report.md'} in {summary['timings']['total_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
