"""The cluster's measurements (issue 20): a sweep on the local cluster against the same cells one
after another, a worker killed in a cell, a sweep killed and restarted, and a tuning search on the
cluster against the same search in one process:

    python benchmarks/cluster.py --out runs/cluster [--sweep examples/sweep_demo.toml] [--workers 2]
        [--trials 60] [--docs docs/cluster_results.md]

Every step runs the command line in another process, timed from outside:

0. ``lstmac train`` of a tiny config, N processes one after another and N at once: what the machine
   gives N processes (the naive reference of the speed-up);
1. ``lstmac sweep SWEEP --no-cluster`` (the cells one after another) and ``--workers N`` (the local
   cluster): wall-clock time, and whether the two results tables hold the same numbers;
2. the same cluster sweep, one worker killed (SIGKILL) while a cell trains: the cell's attempts,
   and the table against the undisturbed one;
3. the same cluster sweep, the whole command (client and cluster) killed once some cells are
   finished and one is training, then run again: which cells ran again, and the table;
4. ``lstmac tune --controllers KIND --setting SETTING --trials T`` in one process and with
   ``--workers N``: wall-clock time and best J.

It writes OUT/report.md, OUT/cluster.json and, with ``--docs``, the same report there.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from lstmac.store.io import atomic_write_text, run_metadata, write_json

#: the plain trainings of the naive reference (tests/store/test_crash_safety.py's tiny run)
TINY = """seed = 0
[train]
episodes = 6
ramp_episodes = 2
duration = 4.0
hidden_size = 8
val_every = 2
val_scales = [0.5]
val_random = 0
checkpoint_every = 2
normalisation_runs = 4
offset_samples = 20
"""


def lstmac(*args: str) -> list[str]:
    return [sys.executable, "-m", "lstmac.cli", *args]


def timed(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{res.stderr[-3000:]}")
    return time.perf_counter() - t0


def numbers(out: Path) -> pd.DataFrame:
    df = pd.read_csv(out / "results.csv")
    return df[[c for c in df.columns if not c.endswith("seconds")]]


def same(a: Path, b: Path) -> bool:
    try:
        pd.testing.assert_frame_equal(numbers(a), numbers(b))
    except AssertionError:
        return False
    return True


def attempts(out: Path) -> dict[str, int]:
    return {
        d.name: len((d / "attempts.jsonl").read_text().splitlines())
        for d in sorted((out / "cells").iterdir())
        if (d / "attempts.jsonl").exists()
    }


def episodes_done(cell: Path) -> int:
    try:
        return int(json.loads((cell / "train" / "checkpoint" / "state.json").read_text())["episode"])
    except (OSError, ValueError, KeyError):
        return 0


def training_cell(out: Path) -> Path | None:
    """A cell that has checkpointed two episodes and is not finished."""
    for d in sorted((out / "cells").glob("cell-*")) if (out / "cells").exists() else []:
        if episodes_done(d) >= 2 and not (d / "result.json").exists():
            return d
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--sweep", type=Path, default=Path("examples/sweep_demo.toml"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--tune", nargs=2, default=["cl-mrac", "limits"], metavar=("KIND", "SETTING"))
    ap.add_argument(
        "--tune-seeds",
        type=int,
        nargs="+",
        default=[0, 1, 2],
        help="the searches' sampler seeds (default 0 1 2: each search in one process and on the cluster)",
    )
    ap.add_argument(
        "--steps",
        nargs="+",
        choices=["sweep", "tune"],
        default=["sweep", "tune"],
        help="what to measure (the other step's numbers are taken from OUT/cluster.json)",
    )
    ap.add_argument("--docs", type=Path)
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    subs = {"sweep": ("serial", "cluster", "fault", "resume", "plain-0"), "tune": ("tune-local", "tune-cluster")}
    for step in args.steps:
        for sub in subs[step]:
            if (out / sub).exists():
                raise SystemExit(f"{out / sub} exists: give a fresh --out (or leave --steps {step} out)")
    rec: dict = json.loads((out / "cluster.json").read_text()) if (out / "cluster.json").exists() else {}
    if "sweep" not in args.steps and "serial_s" not in rec:
        raise SystemExit(f"{out / 'cluster.json'} has no sweep measurement: run --steps sweep first")
    if "sweep" in args.steps:
        rec.update(measure_sweep(args, out))
    if "tune" in args.steps:
        rec["tune"] = measure_tune(args, out)
    rec["meta"] = run_metadata(argv=sys.argv[1:])
    write_json(out / "cluster.json", rec)
    text = render(rec, args)
    atomic_write_text(out / "report.md", text)
    if args.docs:
        atomic_write_text(args.docs, text)
    print(text)
    return 0


def measure_sweep(args: argparse.Namespace, out: Path) -> dict:
    rec: dict = {"sweep": str(args.sweep), "workers": args.workers}
    sweep = lstmac("sweep", str(args.sweep), "--quiet", "--out")

    # the naive reference: what this machine gives N processes at once, against one after another
    print("0. N plain trainings one after another and at once", flush=True)
    cfg = out / "tiny.toml"
    cfg.write_text(TINY)
    env = {**os.environ, "LSTMAC_CPU_DEVICES": "1"}
    train = [
        lstmac("train", "--config", str(cfg), "--quiet", "--out", str(out / f"plain-{i}"))
        for i in range(2 * args.workers)
    ]
    t0 = time.perf_counter()
    for cmd in train[: args.workers]:
        subprocess.run(cmd, check=True, capture_output=True, env=env)
    one_by_one = time.perf_counter() - t0
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        for cmd in train[args.workers :]
    ]
    if any(p.wait() != 0 for p in procs):
        raise SystemExit("a plain training failed")
    rec["plain"] = {"one_after_another_s": one_by_one, "at_once_s": time.perf_counter() - t0}
    rec["plain"]["speedup"] = one_by_one / rec["plain"]["at_once_s"]
    print(f"   {rec['plain']}", flush=True)

    print("1. the cells one after another", flush=True)
    rec["serial_s"] = timed(sweep + [str(out / "serial"), "--no-cluster"])
    print(f"   {rec['serial_s']:.0f} s; 2. on the local cluster", flush=True)
    rec["cluster_s"] = timed(sweep + [str(out / "cluster"), "--workers", str(args.workers)])
    rec["cells"] = len(pd.read_csv(out / "serial" / "results.csv"))
    rec["cluster_same"] = same(out / "serial", out / "cluster")
    print(f"   {rec['cluster_s']:.0f} s, same numbers: {rec['cluster_same']}", flush=True)

    print("3. a worker killed in a cell", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        sweep + [str(out / "fault"), "--workers", str(args.workers)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    killed = None
    while killed is None and proc.poll() is None:
        cell = training_cell(out / "fault")
        if cell is not None:
            pid = json.loads((cell / "attempts.jsonl").read_text().splitlines()[-1])["pid"]
            os.kill(pid, signal.SIGKILL)
            killed = {
                "cell": cell.name,
                "pid": pid,
                "episodes_done": episodes_done(cell),
                "at_s": time.perf_counter() - t0,
            }
        time.sleep(0.2)
    _, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"the sweep with a killed worker failed:\n{err[-3000:]}")
    rec["fault"] = {
        "killed": killed,
        "seconds": time.perf_counter() - t0,
        "rc": proc.returncode,
        "attempts": attempts(out / "fault"),
        "same": same(out / "serial", out / "fault"),
    }
    print(f"   {rec['fault']}", flush=True)

    print("4. the whole sweep killed, then run again", flush=True)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        sweep + [str(out / "resume"), "--workers", str(args.workers)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    finished_before: list[str] = []
    while proc.poll() is None:
        cells = out / "resume" / "cells"
        done = sorted(d.name for d in cells.glob("cell-*") if (d / "result.json").exists()) if cells.exists() else []
        if len(done) >= rec["cells"] // 3 and training_cell(out / "resume") is not None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            finished_before = done
            break
        time.sleep(0.2)
    first = time.perf_counter() - t0
    again = timed(sweep + [str(out / "resume"), "--workers", str(args.workers)])
    att = attempts(out / "resume")
    rec["resume"] = {
        "killed_after_s": first,
        "finished_before": finished_before,
        "rerun_s": again,
        "ran_again": sorted(c for c, n in att.items() if n > 1),
        "finished_cells_run_again": sorted(c for c in finished_before if att.get(c, 0) > 1),
        "same": same(out / "serial", out / "resume"),
    }
    print(f"   {rec['resume']}", flush=True)

    return rec


def measure_tune(args: argparse.Namespace, out: Path) -> dict:
    kind, setting = args.tune
    print("5. tuning in one process and on the cluster", flush=True)
    res: dict = {"kind": kind, "setting": setting, "trials": args.trials, "runs": {"local": [], "cluster": []}}
    for seed in args.tune_seeds:
        tune = lstmac(
            "tune",
            "--controllers",
            kind,
            "--setting",
            setting,
            "--trials",
            str(args.trials),
            "--seed",
            str(seed),
            "--quiet",
            "--out",
        )
        for name, extra in (("local", []), ("cluster", ["--workers", str(args.workers)])):
            folder = out / f"tune-{name}" / f"seed-{seed}"
            secs = timed(tune + [str(folder), *extra])
            data = json.loads((folder / f"trials_b747_{setting}_{kind}.json").read_text())
            res["runs"][name].append(
                {
                    "seed": seed,
                    "seconds": secs,
                    "best_J": data["best_value"],
                    "trials": len(data["trials"]),
                    "best": data["best"],
                }
            )
            print(f"   {name}, seed {seed}: {res['runs'][name][-1]}", flush=True)
    return res


def render(rec: dict, args: argparse.Namespace) -> str:
    import numpy as np

    f = rec["fault"]
    r = rec["resume"]
    t = rec["tune"]
    lines = [
        "# The cluster's measurements",
        "",
        f"`python benchmarks/cluster.py --out {args.out} --docs docs/cluster_results.md` on this machine "
        f"({os.cpu_count()} cores), {time.strftime('%Y-%m-%d')} (the sweep and the tuning can be measured apart: "
        "`--steps sweep`, `--steps tune`).",
        "",
        f"## A sweep of {rec['cells']} cells ({rec['sweep']})",
        "",
        "| run | wall-clock (s) | the same numbers as the cells one after another |",
        "| --- | --- | --- |",
        f"| the cells one after another (`--no-cluster`) | {rec['serial_s']:.0f} | |",
        f"| local cluster, {rec['workers']} workers | {rec['cluster_s']:.0f} | {rec['cluster_same']} |",
        f"| local cluster, a worker killed in a cell | {f['seconds']:.0f} | {f['same']} |",
        f"| local cluster, killed after {r['killed_after_s']:.0f} s and run again | {r['killed_after_s'] + r['rerun_s']:.0f} "
        f"({r['rerun_s']:.0f} the second run) | {r['same']} |",
        "",
        f"Speed-up of the cluster: {rec['serial_s'] / rec['cluster_s']:.2f}x with {rec['workers']} workers. The "
        f"naive reference, measured in the same run: {rec['workers']} plain `lstmac train` processes at once "
        f"against one after another give {rec['plain']['speedup']:.2f}x "
        f"({rec['plain']['one_after_another_s']:.0f} s one after another, {rec['plain']['at_once_s']:.0f} s at "
        "once): the most this machine gives any N processes.",
        "",
        f"**The worker killed**: {f['killed']['cell']}'s worker (pid {f['killed']['pid']}), SIGKILL after "
        f"{f['killed']['episodes_done']} checkpointed episodes, {f['killed']['at_s']:.0f} s into the sweep; the "
        f"cell started {f['attempts'][f['killed']['cell']]} times, every other cell once "
        f"({sum(1 for n in f['attempts'].values() if n > 1)} cell(s) started more than once). The sweep ended "
        f"with rc {f['rc']}.",
        "",
        f"**The sweep killed and run again**: {len(r['finished_before'])} cells were finished when the command "
        f"(client and cluster) was killed; the second run started again only {', '.join(r['ran_again']) or 'none'} "
        f"(the finished cells run again: {', '.join(r['finished_cells_run_again']) or 'none'}).",
        "",
        f"## A tuning search: `{t['kind']}`, {t['setting']}, {t['trials']} trials, sampler seeds "
        f"{', '.join(str(r['seed']) for r in t['runs']['local'])}",
        "",
        "| where | wall-clock per search (s), median [min, max] | best J per seed | best J median |",
        "| --- | --- | --- | --- |",
    ]
    for name, runs in t["runs"].items():
        secs = [r["seconds"] for r in runs]
        js = [r["best_J"] for r in runs]
        where = "one process" if name == "local" else f"local cluster, {rec['workers']} workers"
        lines.append(
            f"| {where} | "
            f"{np.median(secs):.0f} [{min(secs):.0f}, {max(secs):.0f}] | "
            f"{', '.join(f'{j:.4f}' for j in js)} | {np.median(js):.4f} |"
        )
    lines += [
        "",
        "The cluster's search shares one Optuna study (a journal file) between its workers, each with a TPE "
        "sampler seeded apart and the constant liar: the same budget, not the same trials. Each worker builds "
        "the objective and compiles its loop before its first trial, so a search of cheap trials is slower on "
        "a cluster of one machine than in one process; the cluster pays where a trial costs more than that "
        "start.",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
