"""Every learned row of several ``benchmarks/learned.py`` runs in one table per plant and setting,
beside every peer (issue 19: the training methods x base laws against every peer):

    python benchmarks/learned_summary.py --runs runs/learned runs/learned-gru ... --out runs/learned-summary \
        --docs docs/learned_summary_results.md

No computation: it reads each run folder's merged benchmark files (``OUT/<case>/benchmark_*.json``
and ``refs_*.json``, peers.py's rows and the run's learned rows on the same schedules and run
seeds), names each learned row by its kind, its method and the run's non-default training flags of the
differentiable stages
(``--val-generator``, ``--diff-train``, ``--diff-lr``, ``--surrogate``, ``--train-scales``,
``--generator``, read from the run's run.json with learned.py's own parser), keeps the first of two rows of the same name (the same
models; the ANN's supervised rows are peers.py's ``ann+lstm`` and ``ann+gru``), and writes the merged files under OUT/<case>/ and one table per plant and setting, ordered
by the Monte Carlo median peak error (peers.py's ``headline``), with the plant's other schedules
(b747 paper-test x 0.1) below it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lstmac.experiments.benchmark import BenchmarkResult
from lstmac.store.io import atomic_write_text, run_metadata, write_json

sys.path.insert(0, str(Path(__file__).parent))
from learned import CASES, parser  # noqa: E402
from peers import _results, compact_table, headline  # noqa: E402

#: learned.py's options that change what a method trains (its parser's dests), in the order they are named
FLAGS = ("generator", "train_scales", "val_generator", "diff_lr", "surrogate", "diff_train")


def recipe(argv: list[str]) -> tuple[str, str]:
    """``(plant, tag)`` of a learned.py command line, read with learned.py's own parser: the tag
    names the options of FLAGS that differ from their defaults."""
    ap = parser()
    args = ap.parse_args(["--out", "-", "--peers", "-", *argv])
    tag = []
    for dest in FLAGS:
        value = getattr(args, dest)
        if value == ap.get_default(dest):
            continue
        if dest == "diff_train":
            tag += [v.replace("=", " ") for v in value]
        else:
            tag.append(f"{dest} {' '.join(map(str, value)) if isinstance(value, list) else value}")
    return args.plant, ", ".join(tag)


def _same(a, b) -> bool:
    """Two rows with the same runs: the same metrics of every run (their names and timings aside)."""
    da, db = a.to_dict(), b.to_dict()
    return da["metrics"] == db["metrics"] and da.get("members") == db.get("members")


def merge(runs: list[Path], plant: str, case: str, setting: str, stem: str) -> BenchmarkResult | None:
    """One case's table over the runs: the first run's peers, then every run's learned rows."""
    merged, seen, peers, first = None, set(), {}, None
    for run in runs:
        meta = json.loads((run / "run.json").read_text())
        p, tag = recipe(meta["argv"])
        if p != plant:
            continue
        res = _results(run / case, stem).get(setting)
        if res is None:
            continue
        if merged is None:
            merged, first = BenchmarkResult.from_dict(res.to_dict()), run / case
            merged.controllers = [c for c in merged.controllers if " (" not in c.kind]
            seen = {c.kind for c in merged.controllers}
            peers = {c.kind: c for c in merged.controllers}
        elif list(res.run_seeds) != list(merged.run_seeds):
            raise SystemExit(f"{run / case}: other run seeds than {first}'s ({setting})")
        for c in res.controllers:
            if " (" not in c.kind:
                continue
            kind, method = c.kind[:-1].split(" (", 1)
            if kind in peers and _same(c, peers[kind]):  # the ANN's supervised rows: peers.py's own
                continue
            name = c.kind if not tag or method == "supervised" else f"{kind} ({method}, {tag})"
            if name in seen:
                continue
            c.kind = name
            seen.add(name)
            merged.controllers.append(c)
    return merged


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=Path, nargs="+", required=True, help="learned.py's OUT folders")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--docs", type=Path, default=None, help="also write the report there")
    args = ap.parse_args()
    missing = [str(r) for r in args.runs if not (r / "run.json").exists()]
    if missing:
        ap.error(f"not a learned.py run folder (no run.json): {', '.join(missing)}")
    lines = [
        "# Every learned row against every peer",
        "",
        "`python benchmarks/learned_summary.py " + " ".join(sys.argv[1:]) + "`",
        "",
        "Each learned row: the median over its 3 training seeds' models (the seed spread in brackets), "
        "named by its method and its run's training flags (the ANN's supervised rows are the peers' table's "
        "`ann+lstm` and `ann+gru`); the Monte Carlo 90th percentile and the "
        "diverged count pool the runs of all 3 models.  Peak and RMS e_y in the plant's output units "
        "(b747: e_q in deg/s; wing rock: roll angle in deg), TV of u in deg.",
        "",
    ]
    for plant, cases in CASES.items():
        large_case, mc_case = list(cases)[0], list(cases)[-1]
        sched, scale = cases[large_case]
        for setting in ("ideal", "limits", "real"):
            found = False
            for case in cases:
                for stem in ("benchmark", "refs"):
                    res = merge(args.runs, plant, case, setting, stem)
                    if res is not None:
                        write_json(args.out / case / f"{stem}_{plant}_{setting}.json", res.to_dict())
                        found = True
            if not found:
                continue
            table = headline(
                args.out, setting, large_case=large_case, mc_case=mc_case, large_name=f"{sched} x {scale:g}"
            )
            if table:
                lines += [f"## {plant}, {setting}", "", *table, ""]
            for case in list(cases)[1:-1]:  # the other schedules (the b747's paper-test x 0.1)
                res = _results(args.out / case).get(setting)
                if res is not None:
                    lines += [f"### {plant}, {setting}: {res.schedule}", "", *compact_table([res]), ""]
    atomic_write_text(args.out / "report.md", "\n".join(lines) + "\n")
    write_json(args.out / "run.json", run_metadata(seed=None, argv=sys.argv[1:], runs=[str(r) for r in args.runs]))
    if args.docs is not None:
        atomic_write_text(args.docs, "\n".join(lines) + "\n")
    print(f"wrote {args.out / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
