"""The training methods over the base laws, on one budget, against every peer (issue 19):

    python benchmarks/learned.py --out runs/learned --peers runs/peers
    python benchmarks/learned.py --out runs/learned --peers runs/peers --bases ann cl-mrac l1 --settings limits real

For each base law (``--bases``: ann, cl-mrac, l1, mrac) and network (``--networks``), every learned
compensator goes through the same chain as the benchmark's ann+lstm (benchmarks/peers.py), one
model per training seed (``--seeds``, default 0 1 2):

1. **ideal**: the reproduction's recipe (experiments/reproduce.toml, 300 episodes) over the base
   law, without limits: the common start of every method (for the ANN, peers.py's own models);
2. **limits**, then **real** (and with ``--settings ideal`` an **ideal** stage from the pretraining,
   without the rate flag, at the limits stage's constant learning rate 1e-3 and 15-episode ramp):
   ``--episodes`` episodes (default 120, the recipe's) in the setting, each stage warm-started from
   the previous stage's model of the same method (real from limits), by one of
   * ``supervised``: the paper's target (-f_tilde) with the recipe (train_saturation.toml,
     train_real.toml; rate-informed): peers.py's learned rows, for the ANN;
   * ``differentiable``: the closed loop's tracking cost, its gradient through the whole loop
     (``--method differentiable``; the actuator's clips with the straight-through surrogate), on
     f_train's scales and ``--generator`` schedules of the Monte Carlo generator's train split;
   * ``warm``: half the episodes supervised, then half differentiable;
   * ``fine`` (not in the default ``--methods``): the supervised method's model of the setting, then
     ``--episodes`` differentiable episodes from it, without the k_lstm ramp (twice the budget: a
     fine-tuning of the supervised row, reported as such);
   * ``differentiable-ftrain`` (with ``--ftrain-alone``): as differentiable, on f_train alone.

The base law runs with its tuned values of the setting (experiments/tuned.toml; the ideal stage
with the limits' values), the ANN with the preset's gains (as peers.py's rows).  Every model is
then run on b747 paper-test x 1 and x 0.1 (``--plant wing-rock``: wing-rock-test x 0.5, with wing
rock's presets and peers.py's wing-rock models) and on the Monte Carlo benchmark's test schedules
(the same schedules and run seeds as peers.py's), and its rows join peers.py's saved tables
(``--peers``), so every ratio to ``mpc`` and ``clairvoyant`` is read in the same tables as the
peers'.  It writes OUT/report.md (the tables, the training cost per method), OUT/<case>/ with the
merged benchmark files, OUT/summary.json and OUT/run.json; ``--resume`` keeps every trained model and
every row already run.  ``--work DIR`` keeps the models and the rows in DIR, so that one process per
base law can run at once (each into its own OUT) and a last run over all of them writes the report.
It runs on one CPU device unless ``LSTMAC_CPU_DEVICES`` is set (see :func:`main`).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from lstmac import configure_cpu_devices
from lstmac.core.uncertainty import get_uncertainty
from lstmac.experiments.benchmark import BenchmarkResult, ControllerRuns, run_benchmark
from lstmac.experiments.tuned import tuned_tables
from lstmac.store.io import atomic_write_text, run_metadata, write_json

sys.path.insert(0, str(Path(__file__).parent))
from peers import RECIPES  # noqa: E402  (the comparison's own training presets, per plant)

METHODS = ("supervised", "differentiable", "warm")
#: every method train_chain knows (fine: differentiable from the supervised model of the setting)
ALL_METHODS = (*METHODS, "differentiable-ftrain", "fine")
BASES = ("ann", "cl-mrac", "l1", "mrac")
#: plant -> setting -> the training preset of its stage (peers.py's)
PRESETS = {plant: dict(zip(("ideal", "limits", "real"), presets)) for plant, presets in RECIPES.items()}
#: plant -> case (peers.py's folder) -> (schedule, scale or None for random)
CASES = {
    "b747": {"b747-large": ("paper-test", 1.0), "b747-small": ("paper-test", 0.1), "b747-random": ("random", None)},
    "wing-rock": {"wing-rock": ("wing-rock-test", 0.5), "wing-rock-random": ("random", None)},
}


def label(base: str, net: str, method: str) -> str:
    """A learned row's name: the controller kind and its training method."""
    return f"{base}+{net} ({method})"


def _base_values(base: str, setting: str, plant: str = "b747") -> dict:
    """The config layers that put the compensator over ``base`` with its tuned values of ``setting``."""
    if base == "ann":
        return {}
    values = tuned_tables(plant, setting).get(base, {}).get(base)
    if not values:
        raise SystemExit(f"experiments/tuned.toml has no {plant} {setting} values for {base}")
    return {"controller": {base: dict(values)}}


def _train(cfg, folder: Path, seeds: list[int], *, normalisation, init_from, progress: bool):
    from lstmac.store.model import load_model
    from lstmac.training.runs import experiment_for_training, run_training

    run = run_training(
        cfg,
        folder,
        seeds=seeds,
        resume=True,
        progress=progress,
        seed_folders=True,
        normalisation=normalisation,
        init_from=init_from,
    )
    exp = experiment_for_training(cfg)
    nets = [load_model(d, design=exp.design, dt=cfg.simulation.dt).component.net for d in run.model_dirs]
    return run, nets


def _training_seconds(folder: Path) -> float:
    """A training folder's own time (its run.json: the first run's, whichever process takes it back)."""
    try:
        return float(json.loads((Path(folder) / "run.json").read_text())["seconds"])
    except (OSError, KeyError, ValueError, TypeError):
        return float("nan")


def train_chain(
    root: Path,
    base: str,
    net: str,
    methods: list[str],
    seeds: list[int],
    *,
    episodes: int,
    generator: int,
    settings: list[str],
    peers: Path | None,
    progress: bool,
    quick: bool = False,
    scales: list[float] | None = None,
    val_generator: int = 0,
    plant: str = "b747",
    diff_lr: float | None = None,
    surrogate: str | None = None,
    diff_train: dict | None = None,
) -> tuple[dict[str, dict[str, list[str]]], dict[str, float]]:
    """Train one base law's compensators: ``({setting: {method: [model folder per seed]}}, {stage: seconds})``.
    ``val_generator`` generator schedules join the differentiable stages' validation set (at scale 1)."""
    from lstmac.config.schema import experiment_defaults, load_config
    from lstmac.paper.reproduce import quick_overrides

    seconds: dict[str, float] = {}
    small = {**quick_overrides()["train"], "duration": 10.0} if quick else {}
    presets = PRESETS[plant]
    ideal_over = {"train": {**small, "network": net, "base": base}, **_base_values(base, "limits", plant)}
    cfg = load_config(None, ideal_over, base=experiment_defaults(presets["ideal"]))
    # peers.py's models (the ANN's rows): PEERS/models/<net>/ for the b747, PEERS/models/<plant>/<net>/ else
    theirs = None if peers is None else peers / "models" / ("" if plant == "b747" else plant) / net
    own = theirs / "ideal" if theirs is not None and base == "ann" and not quick else None
    ideal, ideal_nets = _train(
        cfg, own or root / f"{base}+{net}" / "ideal", seeds, normalisation=None, init_from=None, progress=progress
    )
    seconds["ideal"] = _training_seconds(ideal.out)
    out: dict[str, dict[str, list[str]]] = {s: {} for s in settings}
    supervised_nets: dict[str, list] = {}  # setting -> the supervised method's models (fine's start)
    if "fine" in methods and "supervised" not in methods:
        methods = ["supervised", *methods]
    for method in sorted(methods, key=lambda m: m != "supervised"):
        prev = ideal_nets
        for setting in ("ideal", "limits", "real"):
            if setting not in settings and not (setting == "limits" and "real" in settings):
                continue
            chain = prev  # the ideal stage starts from the pretraining and leaves the chain as it is
            train = {
                **small,
                "hidden_size": cfg.train.hidden_size,
                "precision": cfg.train.precision,
                "network": net,
                "rate_info": setting != "ideal",
                "base": base,
            }
            if setting == "ideal":  # the other stages' optimiser: constant 1e-3, a 15-episode ramp
                train.update(lr=1e-3, lr_schedule="constant", ramp_episodes=15)
            if quick:
                train["episodes"] = max(2, episodes)
            if scales:  # the setting stage's training scales instead of the preset's
                train["scales"] = list(scales)
            over = {"train": train, **_base_values(base, setting, plant)}
            keep = {"seed": cfg.seed, "plant": cfg.plant, "baseline": cfg.baseline}
            if base == "ann" and setting in ("ideal", "limits"):  # peers.py's rows: the ideal training's ANN
                keep["controller"] = cfg.controller
            stages = {
                "supervised": [("recipe", episodes, 0)],
                "differentiable": [("differentiable", episodes, generator)],
                "differentiable-ftrain": [("differentiable", episodes, 0)],
                "warm": [("recipe", episodes // 2, 0), ("differentiable", episodes - episodes // 2, generator)],
                "fine": [("differentiable", episodes, generator)],
            }
            seconds[f"{method}_{setting}"] = 0.0
            if method == "fine":  # from the supervised model of this setting, without a ramp
                prev = supervised_nets[setting]
            for j, (how, n_ep, gen) in enumerate(stages[method]):
                extra = {"ramp_episodes": min(15, n_ep)} if how == "recipe" else {}
                if how == "differentiable" and val_generator:
                    extra["val_generator"] = val_generator
                if how == "differentiable" and diff_lr is not None:
                    extra.update(lr=diff_lr, lr_schedule="constant")
                if how == "differentiable" and surrogate is not None:
                    extra["surrogate"] = surrogate
                if how == "differentiable" and diff_train:
                    extra.update(diff_train)
                if method == "fine":
                    extra["ramp_episodes"] = 0
                layer = {"train": {**train, "method": how, "episodes": n_ep, "generator": gen, **extra}}
                scfg = load_config(None, {**over, **layer}, base=experiment_defaults(presets[setting]))
                scfg = scfg.model_copy(update=keep)
                where = (
                    theirs / setting
                    if theirs is not None
                    and base == "ann"
                    and not quick
                    and method == "supervised"
                    and setting != "ideal"
                    else root / f"{base}+{net}" / method / setting / (f"stage-{j}" if len(stages[method]) > 1 else "")
                )
                run, prev = _train(
                    scfg, where, seeds, normalisation=ideal.normalisation, init_from=prev, progress=progress
                )
                seconds[f"{method}_{setting}"] += _training_seconds(run.out)
            if method == "supervised":
                supervised_nets[setting] = prev
            if setting == "ideal":
                prev = chain
            if setting in settings:
                out[setting][method] = [str(d) for d in run.model_dirs]
    return out, seconds


def run_rows(
    plant: str,
    setting: str,
    case: str,
    rows: dict[str, tuple[str, str, list[str]]],
    peer: BenchmarkResult,
    *,
    saved: Path,
    resume: bool,
    log,
) -> list[ControllerRuns]:
    """Every learned row on one case's schedules (those of ``peer``, peers.py's saved table), each
    saved to ``saved/<label>.json`` with its model folders (a resumed run takes it back)."""
    from lstmac.core.plant import get_plant

    sched, scale = CASES[plant][case]
    out = []
    for name, (kind, net, dirs) in rows.items():
        f = saved / f"{name.replace(' ', '_').replace('(', '').replace(')', '')}.json"
        if resume and f.exists():
            data = json.loads(f.read_text())
            if data.get("models") == dirs:
                out.append(ControllerRuns.from_dict(data["row"]))
                continue
        log(f"  {case} {setting}: {name}")
        kw = dict(
            plant=plant,
            controllers=[kind],
            setting=setting,
            models={net: dirs},
            tuned=tuned_tables(plant, setting),
            duration=peer.duration,
        )
        if sched == "random":
            res = run_benchmark(n=peer.n, seed=peer.seed, **kw)
        else:
            pl = get_plant(plant)
            unc = get_uncertainty(sched, pl.state_names, scale=scale, m=pl.m)
            res = run_benchmark(schedules=[unc], schedule_name=peer.schedule, run_seeds=peer.run_seeds, **kw)
        if list(res.run_seeds) != list(peer.run_seeds):
            raise SystemExit(f"{case} {setting}: the learned rows ran other run seeds than peers.py's table")
        row = res.controllers[0]
        row.kind = name
        saved.mkdir(parents=True, exist_ok=True)
        write_json(f, {"models": dirs, "row": row.to_dict()})
        out.append(row)
    return out


def switch_peaks(
    setting: str, rows: dict[str, tuple[str, str | None, list[str | None]]], *, seed: int, refs: dict
) -> tuple[list[float], dict[str, list[float]]]:
    """The peak of |e_q| (deg/s) after each switch of b747 paper-test x 1 (0-60 s), per row (a learned
    row: the median over its models): ``(segment starts, {row: [peak per segment]})``."""
    import numpy as np

    from lstmac.config.assembly import build
    from lstmac.core.plant import get_plant
    from lstmac.core.units import RAD2DEG
    from lstmac.experiments.setup import controller_config

    pl = get_plant("b747")
    unc = get_uncertainty("paper-test", pl.state_names, scale=1.0, m=pl.m)
    starts = [float(seg.start) for seg in unc.segments]
    tuned = {**tuned_tables("b747", setting), **refs}
    out: dict[str, list[float]] = {}
    for name, (kind, net, dirs) in rows.items():
        per = []
        for d in dirs:
            cfg = controller_config("b747", kind, setting, tuned=tuned, models=None if d is None else {net: d})
            res = build(cfg).simulator.run(unc, duration=60.0, seed=seed)
            e = np.abs(res.error(pl.output_names[0])) * RAD2DEG
            seg = np.asarray(res["segment"]).astype(int)
            per.append([float(e[seg == i].max()) if np.any(seg == i) else float("nan") for i in range(len(starts))])
        out[name] = [float(v) for v in np.median(np.asarray(per), axis=0)]
    return starts, out


def parser() -> argparse.ArgumentParser:
    """learned.py's command line (benchmarks/learned_summary.py reads a run's flags with it)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--peers", type=Path, required=True, help="peers.py's output folder (its saved tables)")
    ap.add_argument(
        "--plant",
        default="b747",
        choices=sorted(CASES),
        help="the plant (default b747; wing-rock: wing-rock-test x 0.5 and the Monte Carlo schedules)",
    )
    ap.add_argument("--bases", nargs="+", default=list(BASES))
    ap.add_argument("--networks", nargs="+", default=["lstm"])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=ALL_METHODS)
    ap.add_argument(
        "--ftrain-alone",
        action="store_true",
        help="also the differentiable method on f_train alone (differentiable-ftrain)",
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--episodes", type=int, default=120, help="episodes per setting stage (the recipe's 120)")
    ap.add_argument("--generator", type=int, default=8, help="generator train-split schedules in rotation")
    ap.add_argument("--settings", nargs="+", default=["limits", "real"])
    ap.add_argument(
        "--train-scales",
        type=float,
        nargs="+",
        default=None,
        help="the setting stages' f_train scales (default the presets': 0.05 0.12 under the limits)",
    )
    ap.add_argument(
        "--val-generator",
        type=int,
        default=0,
        help="the differentiable stages also validate on this many generator train-split schedules "
        "at their own scale (after the training ones; default 0: the presets' validation set)",
    )
    ap.add_argument(
        "--diff-lr",
        type=float,
        default=None,
        help="the differentiable stages' Adam learning rate, constant (default the preset's: 1e-3)",
    )
    ap.add_argument(
        "--surrogate",
        default=None,
        choices=["straight-through", "smooth"],
        help="the differentiable stages' backward pass of the actuator's clips (default the config's: "
        "straight-through)",
    )
    ap.add_argument(
        "--diff-train",
        nargs="+",
        default=[],
        metavar="KEY=VALUE",
        help="more [train] settings of the differentiable stages (TOML values), e.g. tracking_rate=0.1",
    )
    ap.add_argument("--cases", nargs="+", default=None, help="peers.py's case folders (default: the plant's)")
    ap.add_argument("--quick", action="store_true", help="a smoke test: tiny trainings")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument(
        "--work",
        type=Path,
        default=None,
        help="where the models and the rows live (default OUT): runs into other OUT folders over the "
        "same --work share them (one process per base law at a time)",
    )
    return ap


def main() -> int:
    # one CPU device unless LSTMAC_CPU_DEVICES says otherwise: on this 2-core machine the normalisation
    # rollouts over CL-MRAC with the SVD stack selection, split over two CPU devices, never returned
    # (XLA waiting on a buffer with every thread idle; batches of 200 and 1000 runs; 2026-12-21)
    configure_cpu_devices(None if os.environ.get("LSTMAC_CPU_DEVICES") else 1)
    import matplotlib

    matplotlib.use("Agg")
    from peers import _results, compact_table, headline  # the comparison's own tables

    ap = parser()
    args = ap.parse_args()
    import tomllib

    try:
        diff_train = {
            k.strip(): tomllib.loads(f"v = {v}")["v"] for k, v in (kv.split("=", 1) for kv in args.diff_train)
        }
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        ap.error(f"--diff-train takes KEY=VALUE with a TOML value (strings quoted): {exc}")
    plant = args.plant
    args.cases = list(CASES[plant]) if args.cases is None else args.cases
    unknown = [c for c in args.cases if c not in CASES[plant]]
    if unknown:
        ap.error(f"no {plant} case {', '.join(unknown)}; known: {', '.join(CASES[plant])}")
    methods = list(args.methods) + (["differentiable-ftrain"] if args.ftrain_alone else [])
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    work = args.work or out
    t_start = time.perf_counter()

    def log(msg: str) -> None:
        print(msg, flush=True)

    models: dict[str, dict] = {}
    cost: dict[str, dict[str, float]] = {}
    for base in args.bases:
        for net in args.networks:
            found, secs = train_chain(
                work / "models",
                base,
                net,
                methods,
                args.seeds,
                episodes=args.episodes,
                generator=args.generator,
                settings=args.settings,
                peers=args.peers,
                progress=False,
                quick=args.quick,
                scales=args.train_scales,
                val_generator=args.val_generator,
                plant=plant,
                diff_lr=args.diff_lr,
                surrogate=args.surrogate,
                diff_train=diff_train,
            )
            models[f"{base}+{net}"] = found
            cost[f"{base}+{net}"] = secs
            log(f"models: {base}+{net} " + ", ".join(f"{k} {v:.0f} s" for k, v in secs.items()))
    summary = {"models": models, "training_s": cost, "cases": {}}
    for setting in args.settings:
        for case in args.cases:
            peer = _results(args.peers / case).get(setting)
            if peer is None:
                log(f"{case} {setting}: no peers.py table in {args.peers / case}; passed over")
                continue
            rows = {
                label(b, n, m): (f"{b}+{n}", n, models[f"{b}+{n}"][setting][m])
                for b in args.bases
                for n in args.networks
                for m in methods
                if m in models[f"{b}+{n}"].get(setting, {})
            }
            learned = run_rows(
                plant, setting, case, rows, peer, saved=work / "rows" / case / setting, resume=args.resume, log=log
            )
            merged = BenchmarkResult.from_dict(peer.to_dict())
            merged.controllers += learned
            (out / case).mkdir(parents=True, exist_ok=True)
            write_json(out / case / f"benchmark_{plant}_{setting}.json", merged.to_dict())
            refs = _results(args.peers / case, "refs").get(setting)
            if refs is not None:
                pos = {s: i for i, s in enumerate(merged.run_seeds)}
                sub = merged.subset([pos[s] for s in refs.run_seeds], schedule=refs.schedule)
                sub.controllers = [c for c in sub.controllers if c.kind not in ("mpc", "clairvoyant")] + [
                    c for c in refs.controllers if c.kind in ("mpc", "clairvoyant")
                ]
                write_json(out / case / f"refs_{plant}_{setting}.json", sub.to_dict())
            summary["cases"][f"{case}_{setting}"] = merged.summary()
            write_json(out / "summary.json", summary)
    lines = [
        "# The training methods over the base laws, against every peer",
        "",
        "`python benchmarks/learned.py " + " ".join(sys.argv[1:]) + "`",
        "",
        f"Seeds {' '.join(map(str, args.seeds))}; {args.episodes} episodes per setting stage; "
        f"the differentiable method on the training schedule and {args.generator} generator train-split "
        "schedules"
        + (f", validated also on {args.val_generator} more at their own scale" if args.val_generator else "")
        + (f", learning rate {args.diff_lr:g}" if args.diff_lr else "")
        + (f", the {args.surrogate} surrogate" if args.surrogate else "")
        + "".join(f", {k} = {v}" for k, v in diff_train.items())
        + f"; plant {plant}.",
        "",
    ]
    for setting in args.settings:
        table = headline(out, setting) if plant == "b747" else []
        if table:
            lines += [
                f"## b747 in the {setting} setting (peak and RMS e_q in deg/s, TV of u in deg; 0-60 s)",
                "",
                *table,
                "",
            ]
        for case in args.cases:
            res = _results(out / case).get(setting)
            if res is not None:
                lines += [
                    f"### {case}, {setting}: {res.schedule}",
                    "",
                    *compact_table([res]),
                    "",
                    res.table_markdown(),
                    "",
                ]
    if "b747-large" in args.cases:
        from peers import bounds_for

        for setting in args.settings:
            peer = _results(args.peers / "b747-large").get(setting)
            if peer is None:
                continue
            chosen = {k: (k, None, [None]) for k in ("cl-mrac", "l1", "oracle", "mpc")}
            chosen.update(
                {
                    label(b, n, m): (f"{b}+{n}", n, models[f"{b}+{n}"][setting][m])
                    for b in args.bases
                    for n in args.networks
                    for m in methods
                    if m in models[f"{b}+{n}"].get(setting, {})
                }
            )
            key = {k: v[2] for k, v in chosen.items()}
            saved = work / "rows" / f"switch_peaks_{setting}.json"
            old = json.loads(saved.read_text()) if args.resume and saved.exists() else {}
            if old.get("rows") != key:
                log(f"per-switch peaks, {setting}")
                starts, peaks = switch_peaks(setting, chosen, seed=peer.run_seeds[0], refs=bounds_for("b747"))
                old = {"rows": key, "starts": starts, "peaks": peaks}
                write_json(saved, old)
            starts = old["starts"]  # a segment the run never reaches: NaN (null in the JSON file)
            peaks = {k: [float("nan") if v is None else float(v) for v in vals] for k, vals in old["peaks"].items()}
            mpc = peaks["mpc"]
            top = max(v for v in mpc if v == v)
            if top < 1e-9:  # no limits: mpc cancels f exactly, a ratio to it means nothing
                lines += [
                    f"## Peak e_q after each switch, paper-test x 1, {setting}",
                    "",
                    f"Not shown: `mpc` is exact in the {setting} setting (its peak {top:.1e} deg/s).",
                    "",
                ]
                continue
            shown = [i for i in range(1, len(starts)) if mpc[i] == mpc[i] and mpc[i] > 0.02 * top]
            lines += [
                f"## Peak e_q after each switch, paper-test x 1, {setting} (deg/s [x mpc]; learned rows: "
                "median over the seeds' models)",
                "",
                "| controller | " + " | ".join(f"from {starts[i]:g} s" for i in shown) + " | worst x mpc |",
                "| --- |" + " --- |" * (len(shown) + 1),
            ]
            for name, vals in peaks.items():
                worst = max(vals[i] / mpc[i] for i in shown)
                lines.append(
                    f"| `{name}` | "
                    + " | ".join(f"{vals[i]:.3f} [{vals[i] / mpc[i]:.2f}]" for i in shown)
                    + f" | {worst:.2f} |"
                )
            lines.append("")
    lines += [
        "## Training cost (s for 3 seeds at once: each training folder's own run.json; this machine, "
        "shared with another job, one CPU device; the ANN's ideal and supervised rows are peers.py's, on "
        "two)",
        "",
        "| compensator | " + " | ".join(sorted({k for v in cost.values() for k in v})) + " |",
        "| --- |" + " --- |" * len({k for v in cost.values() for k in v}),
    ]
    keys = sorted({k for v in cost.values() for k in v})
    for name, secs in cost.items():
        lines.append(f"| `{name}` | " + " | ".join(f"{secs[k]:.0f}" if k in secs else "" for k in keys) + " |")
    total = time.perf_counter() - t_start
    lines += ["", f"Wall time of this run: {total:.0f} s (a resumed run counts only its own work)."]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    write_json(out / "run.json", run_metadata(seed=args.seeds[0], seeds=args.seeds, argv=sys.argv[1:], total_s=total))
    print(f"wrote {out / 'report.md'} in {total:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
