"""Every controller against every other, and against the references: the comparison of docs/benchmark.md.

    python benchmarks/peers.py --out runs/peers            # everything (about 1.5 h on 2 cores)
    python benchmarks/peers.py --out runs/peers --resume   # continue after an interruption
    python benchmarks/peers.py --out runs/peers --render-only --docs docs/benchmark_results.md

One command rebuilds the whole comparison (issue 18):

1. **models**: trains whatever learned model is missing, each over the seeds (default 0 1 2), in
   each setting it is benchmarked in: the LSTM and the GRU with the reproduction's recipe
   (experiments/reproduce.toml) without limits (ideal); each warm-started from its own seed's model
   and rate-informed under the elevator limits (train_saturation.toml: limits); and again from
   those with the lag, the delay, the noise and the ANN gains ann+lstm runs with there
   (train_real.toml: real).  Already trained models are kept (training resumes bit-identically);
2. **tune** (``--tune``): an Optuna search per peer and setting into OUT/tune/<plant> (``lstmac tune``,
   resumable); a search's best replaces tuned.toml's value where its J is lower, and the tables use
   the result (OUT/tune/tuned.toml); without it, the package's experiments/tuned.toml;
3. **sweeps**: the ANN's F = G sweep on paper-test x 1 (ideal and limits);
4. **tables**: every controller on b747 paper-test x 0.1 and x 1, on the Monte Carlo benchmark
   (``--n`` random test schedules) and on wing rock (wing-rock-test x 0.5, where the canceller holds
   under the limits, and ``--n``/2 random schedules), each in the ideal, limits and real settings;
   every learned row the median over its seeds; the references ``mpc`` (horizon 0.25 s) and
   ``clairvoyant`` beside the canceller on every fixed schedule, and on the first ``--ref-n`` Monte
   Carlo schedules (the generator draws each independently, so they are a random sample) (``mpc`` costs about 6 s and ``clairvoyant`` about 20 s per
   60 s run here, so all 200 would take about 1.5 h per setting): there every controller's rows
   are those of its runs on the same schedules, with the same run seeds;
5. **the fine step** (``fine``): in each cell of ``FINE_CELLS`` (the b747's and wing rock's ideal
   settings, wing rock's limits), every peer whose optimum sits on the upper end of a rate at
   dt = 0.01 (where RK4 stops being faithful) searched again at dt = 0.0025 with the ranges x 4
   (OUT/tune/<plant>-<setting>-fine/<kind>), and the peers with the canceller run there (b747: paper-test
   x 1 and 50 Monte Carlo schedules; wing rock: wing-rock-test x 0.5 and 25; the learned rows,
   trained at 0.01 s, are not);
6. **L1 at equal effort**: L1 over its filter bandwidth on paper-test x 1, against the best
   LSTM-based controller at the same peak |du/dt|;

and writes OUT/report.md (and with ``--docs FILE`` a copy that names this command and its wall
time), OUT/<case>/ with each benchmark's files and figures, OUT/summary.json and OUT/run.json.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from lstmac import ConfigError, configure_cpu_devices
from lstmac.config.settings import SETTINGS
from lstmac.core.uncertainty import get_uncertainty
from lstmac.experiments.benchmark import BenchmarkResult, ControllerRuns, run_benchmark, save_benchmark, unchanged_runs
from lstmac.experiments.tuned import tuned_tables
from lstmac.experiments.tuning import gain_sweep
from lstmac.store.io import atomic_write_text, run_metadata, write_json

PEERS = ["baseline", "ann", "mrac", "cl-mrac", "l1", "deep-mrac", "lb-lstm", "indi", "eso", "kf-dob"]
#: the references: the canceller told at once and one sample late, the bound on the information (mpc), the
#: limit a measuring controller can reach (mpc-measured), the clairvoyant optimum
REFS = ["oracle", "oracle-measured", "mpc", "mpc-measured", "clairvoyant"]
#: the references run on every schedule of a Monte Carlo table (the cheap ones); the others on the subset
CHEAP_REFS = ["oracle", "oracle-measured"]
#: the receding-horizon references, run on the subset
HORIZON_REFS = ["mpc", "mpc-measured"]
NETWORKS = ("lstm", "gru")
#: case -> (plant, schedule, scale or None for random, runs or None for --n)
CASES = {
    "b747-small": ("b747", "paper-test", 0.1),
    "b747-large": ("b747", "paper-test", 1.0),
    "b747-random": ("b747", "random", None),
    "wing-rock": ("wing-rock", "wing-rock-test", 0.5),
    "wing-rock-random": ("wing-rock", "random", None),
}
MPC_HORIZON = 0.25
#: plant -> the length of a fixed schedule's run (s)
CASE_DURATION = {"b747": 60.0, "wing-rock": 110.0}
#: the settings at a finer step: where the dt = 0.01 optima sit on the upper end of a rate, RK4 at
#: 0.01 s stops being faithful; those peers are searched again at FINE_DT (ranges x 0.01/FINE_DT) and
#: every peer is run there
FINE_DT = 0.0025
#: the (plant, setting) cells of the fine step: the b747's and wing rock's ideal settings (every rate
#: on its upper end at dt = 0.01) and wing rock's limits (L1's omega on its upper end)
FINE_CELLS = (("b747", "ideal"), ("wing-rock", "ideal"), ("wing-rock", "limits"))
#: case -> (plant, schedule, scale or None for random, settings), run at FINE_DT
FINE_CASES = {
    "b747-large-fine": ("b747", "paper-test", 1.0, ("ideal",)),
    "b747-random-fine": ("b747", "random", None, ("ideal",)),
    "wing-rock-fine": ("wing-rock", "wing-rock-test", 0.5, ("ideal", "limits")),
    "wing-rock-random-fine": ("wing-rock", "random", None, ("ideal", "limits")),
}
FINE_N = 50
#: plant -> the training presets of the learned rows in the ideal, limits and real settings
RECIPES = {
    "b747": ("reproduce", "train_saturation", "train_real"),
    "wing-rock": ("train_wing_rock", "train_wing_rock_saturation", "train_wing_rock_real"),
}


# ------------------------------------------------------------------ 1. models
def train_models(
    root: Path,
    *,
    plant: str = "b747",
    seeds: list[int],
    networks: tuple[str, ...] = NETWORKS,
    quick: bool = False,
    progress: bool = True,
) -> dict[str, dict[str, list[str]]]:
    """Train (or take back) a plant's learned models: ``{setting: {network: [model folder per seed]}}``
    (b747 in ``root``, another plant in ``root/<plant>``; the presets of :data:`RECIPES`)."""
    from lstmac.config.schema import experiment_defaults, load_config
    from lstmac.paper.reproduce import quick_overrides, saturation_quick_overrides
    from lstmac.store.model import load_model
    from lstmac.training.runs import experiment_for_training, run_training

    out: dict[str, dict[str, list[str]]] = {s: {} for s in SETTINGS}
    ideal_preset, limits_preset, real_preset = RECIPES[plant]
    if plant != "b747":
        root = root / plant
    for net in networks:
        small = quick_overrides()["train"] if quick else {}
        cfg = load_config(None, {"train": {**small, "network": net}}, base=experiment_defaults(ideal_preset))
        t0 = time.perf_counter()
        ideal = run_training(cfg, root / net / "ideal", seeds=seeds, resume=True, progress=progress, seed_folders=True)
        exp = experiment_for_training(cfg)
        nets = [load_model(d, design=exp.design, dt=cfg.simulation.dt).component.net for d in ideal.model_dirs]
        out["ideal"][net] = [str(d) for d in ideal.model_dirs]
        train = {
            **(saturation_quick_overrides() if quick else {}),
            "hidden_size": cfg.train.hidden_size,
            "precision": cfg.train.precision,
            "network": net,
            "rate_info": True,
        }
        prev = nets
        for setting, preset in (("limits", limits_preset), ("real", real_preset)):
            scfg = load_config(None, {"train": train}, base=experiment_defaults(preset))
            keep = {"seed": cfg.seed, "plant": cfg.plant, "baseline": cfg.baseline}
            if setting == "limits":  # the ANN of the ideal training; real keeps its preset's ANN gains
                keep["controller"] = cfg.controller
            scfg = scfg.model_copy(update=keep)
            run = run_training(
                scfg,
                root / net / setting,
                seeds=seeds,
                resume=True,
                progress=progress,
                seed_folders=True,
                normalisation=ideal.normalisation,
                init_from=prev,
            )
            out[setting][net] = [str(d) for d in run.model_dirs]
            prev = [load_model(d, design=exp.design, dt=cfg.simulation.dt).component.net for d in run.model_dirs]
        print(f"models: {plant} {net} trained or found in {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def extra_models(specs: list[str], plant: str, setting: str) -> dict[str, list[str]]:
    """``--model PLANT:SETTING:KIND=DIR[,DIR...]`` (SETTING may be *): models given by hand."""
    from lstmac.experiments.benchmark import expand_model_dirs

    out: dict[str, list[str]] = {}
    for spec in specs:
        where, sep, paths = spec.partition("=")
        if not sep or where.count(":") != 2 or not paths:
            raise SystemExit(f"--model takes PLANT:SETTING:KIND=DIR[,DIR...], got {spec!r}")
        p, s, kind = where.split(":")
        if p == plant and s in ("*", setting):
            out[kind] = [d for part in paths.split(",") for d in expand_model_dirs(part)]
    return out


def keep_better(
    plant: str, setting: str, kind: str, earlier: dict | None, found: dict, folder: Path, dt: float = 0.01
) -> dict:
    """The search's best against the values the package had (tuned.toml): the lower objective J on the
    training schedules wins (as if the earlier values had been one more trial), so a new search never
    makes a peer weaker by its own measure.  Returns both J and which was kept."""
    from lstmac.experiments.tuning import tuning_objective

    j_found = json.loads((folder / f"trials_{plant}_{setting}_{kind}.json").read_text())["best_value"]
    if not earlier or earlier == found:
        return {"search": j_found, "earlier": None, "kept": "search"}
    j_earlier = tuning_objective(kind, earlier, plant=plant, setting=setting, dt=dt)
    return {"search": j_found, "earlier": j_earlier, "kept": "earlier" if j_earlier < j_found else "search"}


def on_upper_end(kind: str, best: dict, dt: float = 0.01, within: float = 0.05) -> list[str]:
    """The rate parameters of a search's best that sit within ``within`` (in log10) of the upper end
    of their range at ``dt`` (the parameters the step, not the loop, limits)."""
    from lstmac.experiments.tuning import RATE_PARAMETERS, space_for

    space, out = space_for(kind, dt), []
    for name in RATE_PARAMETERS:
        comp, _, par = name.partition(".")
        if name in space and par in best.get(comp, {}):
            value = float(best[comp][par])
            if math.log10(space[name][1]) - math.log10(value) <= within:
                out.append(f"{name} = {value:.4g} (upper end {space[name][1]:g})")
    return out


def tune_fine(
    out: Path, tuned_path: str | None, *, trials: int | None, log
) -> tuple[str, dict[str, dict[str, list[str]]], dict[str, dict[str, dict]]]:
    """Search again at :data:`FINE_DT`, in each cell of :data:`FINE_CELLS`, every peer whose dt = 0.01
    optimum sits on the upper end of a rate (:func:`on_upper_end`), into OUT/tune/<plant>-<setting>-fine.
    Returns the fine tuned file (the dt = 0.01 values for the others), per cell (``"plant/setting"``)
    the parameters found on an end, and each search's :func:`keep_better` choice against the dt = 0.01
    values run at the fine step."""
    from lstmac.cli import main as lstmac_main
    from lstmac.experiments.tuned import read_tuned
    from lstmac.store.io import write_toml

    merged, _ = read_tuned(tuned_path)
    all_ends: dict[str, dict[str, list[str]]] = {}
    all_choices: dict[str, dict[str, dict]] = {}
    for plant, setting in FINE_CELLS:
        cell = f"{plant}/{setting}"
        coarse = tuned_tables(plant, setting, tuned_path)
        ends = {k: on_upper_end(k, coarse.get(k, {})) for k in PEERS[1:]}
        all_ends[cell] = {k: v for k, v in ends.items() if v}
        kinds = list(all_ends[cell])
        choices = all_choices.setdefault(cell, {})
        if not kinds:
            continue
        log(
            f"fine step, {cell}: {', '.join(kinds)} sit on an upper end at dt = 0.01; searched again at "
            f"dt = {FINE_DT:g}"
        )
        for kind in kinds:  # a folder per search: a later tuned.toml may put other kinds on an end
            folder = out / "tune" / f"{plant}-{setting}-fine" / kind
            cmd = [
                "tune",
                "--plant",
                plant,
                "--setting",
                setting,
                "--dt",
                str(FINE_DT),
                "--controllers",
                kind,
                "--out",
                str(folder),
                "--resume",
                "--quiet",
            ] + ([] if trials is None else ["--trials", str(trials)])
            if lstmac_main(cmd) != 0:
                raise SystemExit(f"lstmac {' '.join(cmd)} failed")
            found, _ = read_tuned(str(folder / "tuned.toml"))
            tables = found[plant][setting][kind]
            # the dt = 0.01 values, run at the fine step, count as one more trial
            choice = keep_better(plant, setting, kind, coarse.get(kind), tables, folder, dt=FINE_DT)
            choices[kind] = choice
            merged.setdefault(plant, {}).setdefault(setting, {})[kind] = (
                coarse[kind] if choice["kept"] == "earlier" else tables
            )
    path = out / "tune" / "tuned_fine.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    write_toml(str(path), merged)
    return str(path), all_ends, all_choices


def run_fine(out: Path, case: str, setting: str, tuned_path: str, *, n: int, log, resume: bool) -> BenchmarkResult:
    """A plant's peers and the canceller in one setting at :data:`FINE_DT` (no learned rows: they
    are trained at 0.01 s); the case's plant and schedule from :data:`FINE_CASES`."""
    plant, sched, scale, _ = FINE_CASES[case]
    saved = out / case / f"benchmark_{plant}_{setting}.json"
    before = BenchmarkResult.from_dict(json.loads(saved.read_text())) if resume and saved.exists() else None
    tuned = tuned_tables(plant, setting, tuned_path)

    def progress(kind: str, i: int, total: int) -> None:
        log(f"  {case} {setting} at dt = {FINE_DT:g}: {kind} ({i + 1}/{total})")

    kw = dict(
        plant=plant,
        controllers=[*PEERS, "oracle"],
        setting=setting,
        dt=FINE_DT,
        tuned=tuned,
        progress=progress,
        done=_kept(before, tuned, {}, log, case, setting),
    )
    if sched == "random":
        res = run_benchmark(n=n, seed=0, **kw)
    else:
        from lstmac.core.plant import get_plant

        pl = get_plant(plant)
        unc = get_uncertainty(sched, pl.state_names, scale=scale, m=pl.m)
        res = run_benchmark(
            schedules=[unc],
            schedule_name=f"{sched} x {scale:g} at dt = {FINE_DT:g} s",
            duration=CASE_DURATION[plant],
            **kw,
        )
    (out / case).mkdir(parents=True, exist_ok=True)
    write_json(saved, res.to_dict())
    return res


# ------------------------------------------------------------------ 4. tables
def bounds_for(plant: str) -> dict[str, dict]:
    """The references' settings: mpc at its horizon; the clairvoyant over held inputs and over the
    canceller's law (b747), over the baseline's and the canceller's (wing rock, unstable without
    its baseline)."""
    laws = ["baseline", "canceller"] if plant == "wing-rock" else ["held", "canceller"]
    return {
        "mpc": {"mpc": {"horizon": MPC_HORIZON}},
        "mpc-measured": {"mpc-measured": {"horizon": MPC_HORIZON}},
        "clairvoyant": {"clairvoyant": {"laws": laws}},
    }


def ref_kinds(plant: str, setting: str) -> list[str]:
    """The clairvoyant over stage-evaluated laws only refuses a command delay (wing rock, real)."""
    return [r for r in REFS if not (plant == "wing-rock" and setting == "real" and r == "clairvoyant")]


def subset_label(idx: list[int], runs: int, note: str = "") -> str:
    """The references' subset of the Monte Carlo schedules, described."""
    return (
        f"the first {len(idx)} of the {runs} random schedules (each drawn independently by the generator: a "
        f"random sample; indices {', '.join(map(str, idx))}{note})"
    )


def run_case(
    case: str,
    setting: str,
    *,
    models: dict[str, list[str]],
    n: int,
    ref_n: int,
    tuned_path: str | None,
    log,
    saved: BenchmarkResult | None = None,
    saved_refs: BenchmarkResult | None = None,
) -> tuple[BenchmarkResult, BenchmarkResult | None]:
    """One case in one setting: the table, and (random schedules) the references' subset table.

    ``saved``, ``saved_refs``: the case's earlier tables (a resumed run): their rows whose controller
    would run with the same settings and models on the same runs are taken back, and only the others
    run (after a retune, the retuned peers); the numbers are those of a run from scratch."""
    from lstmac.config.assembly import build
    from lstmac.core.generator import ScheduleGenerator
    from lstmac.core.plant import get_plant
    from lstmac.experiments.setup import controller_config

    plant, sched, scale = CASES[case]
    pl = get_plant(plant)
    tuned = {**tuned_tables(plant, setting, tuned_path), **bounds_for(plant)}
    learned = [f"ann+{k}" for k in NETWORKS if k in models]
    refs = ref_kinds(plant, setting)

    def progress(kind: str, i: int, total: int) -> None:
        log(f"  {case} {setting}: {kind} ({i + 1}/{total})")

    if sched != "random":
        unc = get_uncertainty(sched, pl.state_names, scale=scale, m=pl.m)
        dur = CASE_DURATION[plant]
        res = run_benchmark(
            plant=plant,
            controllers=PEERS[:2] + learned + PEERS[2:] + refs,
            setting=setting,
            schedules=[unc],
            schedule_name=f"{sched} x {scale:g}",
            duration=dur,
            tuned=tuned,
            models=models,
            progress=progress,
            done=_kept(saved, tuned, models, log, case, setting),
        )
        return res, None
    runs = n if plant == "b747" else max(1, n // 2)
    res = run_benchmark(
        plant=plant,
        controllers=PEERS[:2] + learned + PEERS[2:] + CHEAP_REFS,
        setting=setting,
        n=runs,
        seed=0,
        tuned=tuned,
        models=models,
        progress=progress,
        done=_kept(saved, tuned, models, log, case, setting),
    )
    if ref_n == 0:
        return res, None
    kept = _kept(saved_refs, tuned, models, log, case, setting, refs=True)
    if saved_refs is not None and set(kept) >= {*HORIZON_REFS, *({"clairvoyant"} & set(refs))}:
        # the references' subset as it was: its schedules, their indices, and mpc's and the clairvoyant's rows
        pos = {s: i for i, s in enumerate(res.run_seeds)}
        idx = [pos[s] for s in saved_refs.run_seeds]
        sub = res.subset(idx, schedule=saved_refs.schedule)
        sub.controllers += [kept[k] for k in REFS if k in kept and k not in CHEAP_REFS]
        return res, sub
    base = build(controller_config(plant, "baseline", setting))
    schedules = ScheduleGenerator(base.design, base.reference, duration=res.duration).schedules(
        runs, seed=0, split="test"
    )
    # the clairvoyant, schedule by schedule from the first until ref_n of them hold (the generator draws
    # every schedule independently, so the first ones are a random sample): its start (the canceller's
    # command held over each step) can diverge where f is stiff, and such a schedule is passed over, and named
    idx, skipped, clair = [], [], []
    for i in range(runs):
        if len(idx) == ref_n or "clairvoyant" not in refs:
            break
        try:
            one = run_benchmark(
                plant=plant,
                controllers=["clairvoyant"],
                setting=setting,
                schedules=[schedules[i]],
                run_seeds=[res.run_seeds[i]],
                schedule_name="subset",
                duration=res.duration,
                tuned=tuned,
            )
        except ConfigError as exc:
            skipped.append((i, str(exc).split(":")[0]))
            log(f"  {case} {setting}: clairvoyant passes over schedule {i}: {exc}")
            continue
        idx.append(i)
        clair.append(one.controllers[0])
    if "clairvoyant" not in refs:
        idx = list(range(min(ref_n, runs)))
    order = np.argsort(idx)
    idx = [idx[j] for j in order]
    # mpc's saved rows stand where they ran on the same schedules with the same settings
    same = saved_refs is not None and list(saved_refs.run_seeds) == [res.run_seeds[i] for i in idx]
    refs_res = run_benchmark(
        plant=plant,
        controllers=HORIZON_REFS,
        setting=setting,
        schedules=[schedules[i] for i in idx],
        run_seeds=[res.run_seeds[i] for i in idx],
        schedule_name="subset",
        duration=res.duration,
        tuned=tuned,
        progress=progress,
        done={k: v for k, v in kept.items() if k in HORIZON_REFS} if same else None,
    )
    note = (
        ""
        if not skipped
        else (f"; passed over, where the clairvoyant's start diverges: {', '.join(str(i) for i, _ in skipped)}")
    )
    sub = res.subset(idx, schedule=subset_label(idx, runs, note))
    sub.controllers += refs_res.controllers
    if clair:
        met = {k: np.concatenate([np.asarray(clair[j].metrics[k]) for j in order]) for k in clair[0].metrics}
        sub.controllers.append(ControllerRuns("clairvoyant", met, sum(c.seconds for c in clair), clair[0].config))
    return res, sub


def _kept(
    saved: BenchmarkResult | None, tuned: dict, models: dict, log, case: str, setting: str, *, refs: bool = False
) -> dict[str, ControllerRuns]:
    """The rows of an earlier table that a run now would repeat exactly (see ``run_case``), logged."""
    if saved is None:
        return {}
    keep = unchanged_runs(saved, tuned=tuned, models=models)
    if refs:
        keep = {k: v for k, v in keep.items() if k in REFS}
    rerun = [c.kind for c in saved.controllers if c.kind not in keep and (not refs or c.kind in REFS)]
    log(
        f"  {case} {setting}{' references' if refs else ''}: {len(keep)} row(s) kept"
        + (f", run again (their settings changed): {', '.join(rerun)}" if rerun else "")
    )
    return keep


# ------------------------------------------------------------------ 5. L1 at equal effort
def l1_at_effort(
    plant: str,
    setting: str,
    target_dudt: float,
    omegas: list[float],
    schedule: str,
    scale: float,
    tuned_path: str | None,
) -> dict:
    """L1 swept over omega on one schedule (its other settings the tuned ones); the lowest peak error
    within a peak |du/dt|."""
    from lstmac.core.plant import get_plant

    pl = get_plant(plant)
    unc = get_uncertainty(schedule, pl.state_names, scale=scale, m=pl.m)
    base = l1_base(plant, setting, tuned_path)
    pts = []
    for om in omegas:
        res = run_benchmark(
            plant=plant,
            controllers=["l1"],
            setting=setting,
            schedules=[unc],
            schedule_name=f"{schedule} x {scale:g}",
            tuned={"l1": {"l1": {**base, "omega": om}}},
        )
        row = res.summary()[0]
        pts.append(
            {
                "omega": om,
                "peak_dudt": row["peak_dudt_median"],
                "peak_e_y": row["peak_e_y_median"],
                "rms_e_y": row["rms_e_y_median"],
            }
        )
    return {
        "points": pts,
        "target_dudt": target_dudt,
        "l1_peak_at_target": l1_best_within(pts, target_dudt),
        "l1_settings": base,
    }


def l1_base(plant: str, setting: str, tuned_path: str | None) -> dict:
    """L1's tuned settings but its bandwidth (the predictor's input): what the effort sweep holds fixed."""
    found = tuned_tables(plant, setting, tuned_path).get("l1", {}).get("l1", {})
    return {k: v for k, v in found.items() if k != "omega"}


def l1_best_within(points: list[dict], target_dudt: float) -> float | None:
    """The lowest L1 peak error among the bandwidths whose peak |du/dt| is within the target's (+1 %)."""
    ok = [
        p["peak_e_y"]
        for p in points
        if p["peak_e_y"] is not None
        and p["peak_dudt"] is not None
        and math.isfinite(p["peak_e_y"])
        and p["peak_dudt"] <= target_dudt * 1.01
    ]
    return min(ok) if ok else None


# ------------------------------------------------------------------ rendering (no computation)
def _results(folder: Path, stem: str = "benchmark") -> dict[str, BenchmarkResult]:
    per = {}
    for f in sorted(folder.glob(f"{stem}_*.json")):
        res = BenchmarkResult.from_dict(json.loads(f.read_text()))
        per[res.setting] = res
    return {s: per[s] for s in SETTINGS if s in per}


def compact_table(results: list[BenchmarkResult]) -> list[str]:
    """One row per controller: median peak error [x mpc, or x the canceller without mpc], median peak
    |du/dt| and the diverged runs, per setting."""
    from lstmac.experiments.benchmark import fmt
    from lstmac.experiments.common import markdown_table

    names = list(dict.fromkeys(c.kind for r in results for c in r.controllers))
    header = ["controller"]
    for r in results:
        ref = next(
            label
            for name, label in (("mpc-measured", "measured"), ("mpc", "mpc"), ("oracle", "oracle"))
            if r.get(name) is not None or name == "oracle"
        )
        header.append(
            f"{r.setting}: peak e_{r.output} ({r.units['y']}) [x {ref}] @ peak du/dt ({r.units['u']}/s), diverged"
        )
    rows = []
    for name in names:
        row = [f"`{name}`"]
        for r in results:
            srow = next((x for x in r.summary() if x["controller"] == name), None)
            if srow is None:
                row.append("")
                continue
            ratio = srow.get("peak_e_y_x_measured", srow.get("peak_e_y_x_mpc", srow.get("peak_e_y_x_oracle")))
            row.append(
                f"{fmt(srow['peak_e_y_median'])}"
                + (f" [{fmt(ratio, 2)}]" if ratio is not None else "")
                + f" @ {fmt(srow['peak_dudt_median'], 1)}, {srow['diverged']}/{srow['runs']}"
            )
        rows.append(row)
    return markdown_table(header, rows)


def headline(
    out: Path,
    setting: str,
    *,
    large_case: str = "b747-large",
    mc_case: str = "b747-random",
    large_name: str = "paper-test x 1",
) -> list[str]:
    """The b747 in one setting, one row per controller: paper-test x 1 read against mpc, the Monte
    Carlo medians (and 90th percentiles) read against the canceller, and the references' subset read
    against mpc and the clairvoyant; ordered by the Monte Carlo median peak error.  ``large_case``,
    ``mc_case`` and ``large_name``: another plant's case folders (wing rock's)."""
    from lstmac.experiments.benchmark import fmt
    from lstmac.experiments.common import markdown_table

    large = _results(out / large_case).get(setting)
    mc = _results(out / mc_case).get(setting)
    sub = _results(out / mc_case, "refs").get(setting)
    if large is None or mc is None:
        return []

    def rows_of(res: BenchmarkResult | None) -> dict[str, dict]:
        return {} if res is None else {r["controller"]: r for r in res.summary()}

    L, M, S = rows_of(large), rows_of(mc), rows_of(sub)
    names = list(dict.fromkeys(list(L) + list(S)))
    names.sort(key=lambda k: (M[k]["peak_e_y_median"] if k in M else math.inf, k))

    def ratio(r: dict, key: str, *refs: str) -> str:
        xs = [r.get(f"{key}_x_{ref}") for ref in refs]
        return "" if all(x is None for x in xs) else " [" + ", ".join(fmt(x, 2) for x in xs) + "]"

    def spread(r: dict, key: str) -> str:
        return "" if f"{key}_seed_min" not in r else f" ({fmt(r[key + '_seed_min'])}-{fmt(r[key + '_seed_max'])})"

    header = [
        "controller",
        f"{large_name}: peak [x measured, x mpc] (seeds)",
        "RMS [x measured, x mpc]",
        "TV u",
        f"Monte Carlo ({mc.n}): peak median / p90 [x oracle]",
        "RMS median / p90 [x oracle]",
        "TV u",
        "diverged",
        f"subset ({sub.n if sub else 0}): peak [x measured, x mpc, x clairvoyant]",
        "RMS [x measured, x mpc, x clairvoyant]",
    ]
    rows = []
    for k in names:
        a, b, c = L.get(k), M.get(k), S.get(k)
        row = [f"`{k}`"]
        row += (
            ["", "", ""]
            if a is None
            else [
                fmt(a["peak_e_y_median"]) + ratio(a, "peak_e_y", "measured", "mpc") + spread(a, "peak_e_y"),
                fmt(a["rms_e_y_median"]) + ratio(a, "rms_e_y", "measured", "mpc"),
                fmt(a["tv_u_median"], 0),
            ]
        )
        row += (
            ["", "", "", ""]
            if b is None
            else [
                f"{fmt(b['peak_e_y_median'])} / {fmt(b['peak_e_y_p90'])}" + ratio(b, "peak_e_y", "oracle"),
                f"{fmt(b['rms_e_y_median'])} / {fmt(b['rms_e_y_p90'])}" + ratio(b, "rms_e_y", "oracle"),
                fmt(b["tv_u_median"], 0),
                f"{b['diverged']}/{b['runs']}",
            ]
        )
        row += (
            ["", ""]
            if c is None
            else [
                fmt(c["peak_e_y_median"]) + ratio(c, "peak_e_y", "measured", "mpc", "clairvoyant"),
                fmt(c["rms_e_y_median"]) + ratio(c, "rms_e_y", "measured", "mpc", "clairvoyant"),
            ]
        )
        rows.append(row)
    return markdown_table(header, rows)


def gap_table(out: Path) -> list[str]:
    """Per case and setting with ``mpc-measured``: the best peer's per-run ratios to it (median / p90 of
    peak and RMS e_y; :meth:`BenchmarkResult.gap`), and the best learned row's."""
    from lstmac.experiments.benchmark import fmt
    from lstmac.experiments.common import markdown_table

    rows = []
    for case in CASES:
        for setting in SETTINGS:
            res = _results(out / case, "refs").get(setting) or _results(out / case).get(setting)
            gap = [] if res is None else res.gap("mpc-measured")
            if not gap:
                continue
            peers = [g for g in gap if not g["controller"].startswith("ann+")]
            learned = [g for g in gap if g["controller"].startswith("ann+")]

            def cell(g: dict | None) -> list[str]:
                if g is None:
                    return ["", "", ""]
                return [
                    f"`{g['controller']}`",
                    f"{fmt(g['peak_ratio_median'], 3)} / {fmt(g['peak_ratio_p90'], 3)}",
                    f"{fmt(g['rms_ratio_median'], 3)} / {fmt(g['rms_ratio_p90'], 3)}",
                ]

            rows.append(
                [case, setting, str(res.n), *cell(peers[0] if peers else None), *cell(learned[0] if learned else None)]
            )
    if not rows:
        return []
    return markdown_table(
        [
            "case",
            "setting",
            "runs",
            "best peer",
            "peak x measured: median / p90",
            "RMS x measured: median / p90",
            "best learned row",
            "peak x measured: median / p90",
            "RMS x measured: median / p90",
        ],
        rows,
    )


def effort_text(setting: str, best: dict, oracle: dict, eff: dict) -> str:
    """The sentence on the best LSTM-based controller against L1 at the same peak |du/dt|."""
    l1p = l1_best_within(eff["points"], eff["target_dudt"])
    o = oracle["peak_e_y_median"]
    text = (
        f"- {setting}: `{best['controller']}` peak e_y {best['peak_e_y_median']:.3f} at peak |du/dt| "
        f"{best['peak_dudt_median']:.1f}"
        + (
            f" ({best['peak_e_y_median'] / o:.2f}x the canceller's {o:.3f}); "
            if o > 1e-9
            else " (the canceller is exact here); "
        )
    )
    if l1p is None:
        text += "no L1 bandwidth stays within that peak |du/dt|"
    else:
        verdict = "the LSTM-based controller is lower" if best["peak_e_y_median"] < l1p else "L1 is lower"
        ratio = f" ({l1p / o:.2f}x the canceller)" if o > 1e-9 else ""
        text += (
            f"the best L1 within the same peak |du/dt| (over its bandwidths): {l1p:.3f}{ratio}; {verdict} by "
            f"{abs(best['peak_e_y_median'] - l1p) / max(l1p, best['peak_e_y_median']) * 100:.0f} %."
        )

    def show(x: float | None, d: int) -> str:
        return "diverged" if x is None or not math.isfinite(x) else f"{x:.{d}f}"

    return (
        text
        + "\n  L1 sweep: "
        + "; ".join(
            f"omega {p['omega']:g}: peak |du/dt| {show(p['peak_dudt'], 1)}, peak e_y {show(p['peak_e_y'], 3)}"
            for p in eff["points"]
        )
    )


def render(out: Path) -> Path:
    """OUT/report.md (and each case's report) from the saved results: no computation."""
    from lstmac.experiments.tuning import GainSweep

    summary = json.loads((out / "summary.json").read_text())
    t = summary.get("timings", {})
    lines = ["# lstmac: every controller on the same benchmark", ""]
    if any(models for per in (summary.get("models") or {}).values() for models in per.values()):
        lines += [
            "Learned rows: the median over the models of the training seeds "
            f"{', '.join(map(str, summary.get('seeds', [])))}, each trained in the setting it runs in (ideal: "
            "the reproduction's recipe; limits: rate-informed, warm-started from the ideal model of its seed; "
            "real: with the lag, the delay, the noise and the ANN gains it runs with, warm-started from the "
            "limits model).",
            "",
        ]
    else:
        lines += ["No learned rows: this run trained no compensator (`--networks` with none).", ""]
    lines += [
        "References: `oracle` (the perfect-knowledge canceller u = -K x - f, told of each switch at once), "
        "`oracle-measured` (the same told one sample late, as a measurement learns of a switch), `mpc` "
        f"(receding horizon {MPC_HORIZON:g} s with a perfect model told at once: the bound on the information), "
        "`mpc-measured` (the same told one sample late: the measured limit, the limit a controller can reach; "
        "`x measured`) and `clairvoyant` (the best input sequence knowing f and r over the whole run; RMS "
        'objective). The real setting samples every controller once per step (`sampling = "step"`), the '
        "ideal and limits settings at every solver stage.",
        "",
    ]
    gaps = gap_table(out)
    if gaps:
        lines += [
            "## The gap each setting leaves: the best peer against the measured limit",
            "",
            "Per run, the ratio of a controller's peak (and RMS) e_y to `mpc-measured`'s on the same schedule "
            "and run seed; its median and 90th percentile over the runs (the Monte Carlo cases: the "
            "references' subset). The best peer is the one of the lowest median peak ratio; the best learned "
            "row beside it where there is one.",
            "",
            *gaps,
            "",
        ]
    for setting in ("limits", "real"):
        table = headline(out, setting)
        if table:
            lines += [
                f"## b747 in the {setting} setting, every controller (peak and RMS e_q in deg/s, total "
                "variation of u in deg; 0-60 s)",
                "",
                *table,
                "",
            ]
    for setting in ("ideal", "limits"):
        sw = summary["cases"].get(f"sweep_{setting}")
        if sw:
            gs = GainSweep(sw["rates"], sw["rows"], sw["setting"], sw["schedule"], sw["oscillation_threshold"])
            lines += [f"## ANN high-gain sweep ({setting})", "", gs.to_markdown(), ""]
    fine = summary.get("fine_step")
    if fine:
        lines += [
            f"## The fine step (dt = {FINE_DT:g} s)",
            "",
            "At dt = 0.01 s these optima sat on the upper end of a rate (the step, not the loop, limited "
            f"them); searched again at dt = {FINE_DT:g} s with the ranges x {0.01 / FINE_DT:g}:",
            "",
        ]
        ends, choices, again_all = fine["ends"], fine.get("choices", {}), fine.get("ends_fine", {})
        if "b747/ideal" not in ends and "ann" in ends:  # a summary written before the cells
            ends, choices, again_all = {"b747/ideal": ends}, {"b747/ideal": choices}, {"b747/ideal": again_all}
        for cell, cell_ends in ends.items():
            for k, v in cell_ends.items():
                if not v:
                    continue
                c = choices.get(cell, {}).get(k)
                kept = (
                    "; not searched again"
                    if c is None
                    else (
                        f"; at dt = {FINE_DT:g}: J {c['search']:.4f} (search) against "
                        + ("the same values" if c["earlier"] is None else f"{c['earlier']:.4f}")
                        + f" (the dt = 0.01 values), {c['kept']} kept"
                    )
                )
                again = again_all.get(cell, {}).get(k)
                kept += (
                    ""
                    if again is None
                    else ("; on an upper end again: " + "; ".join(again) if again else "; inside the wider range")
                )
                lines.append(f"- {cell} `{k}`: {'; '.join(v)}{kept}")
        lines.append("")
    for case in (*CASES, *FINE_CASES):
        for stem, what in (("benchmark", ""), ("refs", " with the references")):
            per = _results(out / case, stem)
            if not per:
                continue
            ordered = list(per.values())
            sub = out / case / ("refs" if stem == "refs" else "")
            save_benchmark(ordered, sub, run_json=False)
            lines += [f"## {case}{what}: {ordered[0].plant}, {ordered[0].schedule}", ""]
            lines += compact_table(ordered) + [""]
            for res in ordered:
                secs = sum(c.seconds for c in res.controllers)
                lines += [
                    f"### {res.setting} ({res.n} run(s) per controller, {secs:.0f} s)",
                    "",
                    res.table_markdown(),
                    "",
                ]
    effort = [(s, summary["cases"][f"l1_effort_{s}"]) for s in SETTINGS if f"l1_effort_{s}" in summary["cases"]]
    if effort:
        lines += ["## The best LSTM-based controller against L1 at the same peak |du/dt| (b747 paper-test x 1)", ""]
        large = {s: r.summary() for s, r in _results(out / "b747-large").items()}
        for setting, eff in effort:
            rows = large.get(setting, [])
            lstm_rows = [r for r in rows if r["controller"].startswith("ann+")]
            oracle = next((r for r in rows if r["controller"] == "oracle"), None)
            if oracle is not None:  # every learned row against the same L1 sweep, at its own peak |du/dt|
                for row in sorted(lstm_rows, key=lambda r: r["peak_e_y_median"]):
                    lines.append(effort_text(setting, row, oracle, {**eff, "target_dudt": row["peak_dudt_median"]}))
        lines.append("")
    for report in sorted((out / "tune").rglob("report.md")):  # the searches behind OUT/tune/tuned.toml
        found = [ln for ln in report.read_text().splitlines() if ln.startswith("- ")]
        where = report.parent.relative_to(out / "tune").as_posix()
        lines += [f"## Tuning: `lstmac tune` into OUT/tune/{where}", "", *found, ""]
    choice = summary.get("tuning_choice", {})
    if choice:
        lines += [
            "## Tuning: each search's best against the values tuned.toml had (the lower J on the training "
            "schedules is kept and used by the tables)",
            "",
            "| plant / setting / kind | J of the search's best | J of the earlier values | kept |",
            "| --- | --- | --- | --- |",
        ]
        for k, c in choice.items():
            old = "same values" if c["earlier"] is None else f"{c['earlier']:.4f}"
            lines.append(f"| {k} | {c['search']:.4f} | {old} | {c['kept']} |")
        lines.append("")
    if t:
        lines += ["## Wall time", "", "| step | seconds |", "| --- | --- |"]
        lines += [f"| {k} | {v:.0f} |" for k, v in t.items()] + [""]
    path = out / "report.md"
    atomic_write_text(path, "\n".join(lines))
    return path


def write_docs(out: Path, docs: Path) -> None:
    """docs/benchmark_results.md (the report, naming the command) and docs/figures/benchmark/."""
    summary = json.loads((out / "summary.json").read_text())
    total = summary.get("timings", {}).get("total_s")
    commands = "; then ".join(summary.get("commands") or [f"python benchmarks/peers.py --out {out} --docs {docs}"])
    head = (
        f"<!-- generated by: {commands} ({'' if total is None else f'{total:.0f} s in all, '}this machine, "
        f"{time.strftime('%Y-%m-%d')}); figures in docs/figures/benchmark/ -->\n"
    )
    text = (out / "report.md").read_text()
    atomic_write_text(docs, head + text)
    figs = docs.parent / "figures" / "benchmark"
    figs.mkdir(parents=True, exist_ok=True)
    for src, dst in (
        ("b747-random/figures/tradeoff_b747_all.png", "tradeoff_b747_random.png"),
        ("b747-large/figures/tradeoff_b747_all.png", "tradeoff_b747_paper_test.png"),
        ("b747-random/figures/boxes_b747_limits.png", "boxes_b747_random_limits.png"),
        ("b747-random/refs/figures/tradeoff_b747_all.png", "tradeoff_b747_random_refs.png"),
        ("wing-rock/figures/tradeoff_wing-rock_all.png", "tradeoff_wing_rock.png"),
    ):
        if (out / src).exists():
            shutil.copyfile(out / src, figs / dst)


# ------------------------------------------------------------------ the job
def main() -> int:
    configure_cpu_devices()
    import matplotlib

    matplotlib.use("Agg")
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="training seeds of the learned rows")
    ap.add_argument("--networks", nargs="*", default=list(NETWORKS), help="learned compensators to train and run")
    ap.add_argument(
        "--train-plants",
        nargs="*",
        default=list(RECIPES),
        help="the plants whose learned rows are trained and run (default: all of RECIPES)",
    )
    ap.add_argument(
        "--model",
        action="append",
        default=[],
        help="PLANT:SETTING:KIND=DIR[,DIR...] (SETTING may be *): models given by hand (wing rock's)",
    )
    ap.add_argument("--n", type=int, default=200, help="random schedules of the Monte Carlo benchmark (default 200)")
    ap.add_argument(
        "--ref-n",
        type=int,
        default=10,
        help="Monte Carlo schedules (the first ones) that mpc and the clairvoyant run on",
    )
    ap.add_argument(
        "--ref-cases",
        nargs="*",
        default=["b747-random", "wing-rock-random"],
        help="the Monte Carlo cases whose first --ref-n schedules mpc and the clairvoyant run on",
    )
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS))
    ap.add_argument(
        "--cases",
        nargs="+",
        default=["sweep", *CASES, "fine", "l1-effort"],
        help="the steps to run: sweep, the cases of CASES, fine (the cells of FINE_CELLS searched and run "
        f"at dt = {FINE_DT:g}), l1-effort",
    )
    ap.add_argument("--tune", action="store_true", help="tune every peer first (OUT/tune), and use its values")
    ap.add_argument(
        "--trials", type=int, default=None, help="with --tune: trials per search (default 30 per dimension)"
    )
    ap.add_argument("--tune-plants", nargs="+", default=["b747", "wing-rock"], help="with --tune: the plants to tune")
    ap.add_argument("--quick", action="store_true", help="a smoke test: tiny training, few runs")
    ap.add_argument("--resume", action="store_true", help="keep the cases OUT already holds")
    ap.add_argument("--render-only", action="store_true", help="rebuild the reports from OUT's saved results")
    ap.add_argument("--docs", type=Path, help="also write this file (docs/benchmark_results.md) and its figures")
    args = ap.parse_args()
    out = args.out
    if args.render_only:
        print(f"wrote {render(out)}")
        if args.docs:
            write_docs(out, args.docs)
        return 0
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"cases": {}, "timings": {}}
    if args.resume and (out / "summary.json").exists():
        summary = json.loads((out / "summary.json").read_text())
    summary["seeds"] = args.seeds
    summary.setdefault("commands", []).append(" ".join(["python", "benchmarks/peers.py", *sys.argv[1:]]))

    def log(msg: str) -> None:
        print(msg, flush=True)

    t0 = time.perf_counter()
    trained = {
        plant: train_models(
            out / "models",
            plant=plant,
            seeds=args.seeds,
            networks=tuple(args.networks),
            quick=args.quick,
            progress=False,
        )
        if args.networks
        else {s: {} for s in SETTINGS}
        for plant in args.train_plants
    }
    summary["models"] = trained
    # a resumed run keeps the first run's training time (its own check of the models is counted apart)
    key = "models_s" if "models_s" not in summary["timings"] else "models_check_on_resume_s"
    summary["timings"][key] = time.perf_counter() - t0
    write_json(out / "summary.json", summary)

    tuned_path = None
    if args.tune:
        from lstmac.cli import main as lstmac_main
        from lstmac.experiments.tuned import read_tuned
        from lstmac.store.io import write_toml

        tuned, _ = read_tuned(None)  # what is not searched (ann+lstm's real ANN gains) stays as it is
        for plant in args.tune_plants:
            # `lstmac tune` into OUT/tune/<plant> (<plant>-<setting> for one setting): every finished
            # search is kept there, so an interrupted tune resumes (--resume on a new folder starts it)
            all_settings = list(args.settings) == list(SETTINGS)
            folder = out / "tune" / (plant if all_settings else f"{plant}-{args.settings[0]}")
            t0 = time.perf_counter()
            cmd = [
                "tune",
                "--plant",
                plant,
                "--controllers",
                *PEERS[1:],
                "--out",
                str(folder),
                "--resume",
                "--quiet",
                "--setting",
                "all" if all_settings else args.settings[0],
            ]
            if len(args.settings) not in (1, len(SETTINGS)):
                raise SystemExit("--tune takes one setting or all of them")
            if args.trials is not None:
                cmd += ["--trials", str(args.trials)]
            if lstmac_main(cmd) != 0:
                raise SystemExit(f"lstmac {' '.join(cmd)} failed")
            found, _ = read_tuned(str(folder / "tuned.toml"))
            for plant_key, per in found.items():
                for setting, kinds in per.items():
                    for kind, tables in kinds.items():
                        earlier = tuned.get(plant_key, {}).get(setting, {}).get(kind)
                        choice = keep_better(plant_key, setting, kind, earlier, tables, folder)
                        summary.setdefault("tuning_choice", {})[f"{plant_key}/{setting}/{kind}"] = choice
                        tuned.setdefault(plant_key, {}).setdefault(setting, {})[kind] = (
                            earlier if choice["kept"] == "earlier" else tables
                        )
            key = f"tune_{plant}_s"
            summary["timings"][key] = summary["timings"].get(key, 0.0) + time.perf_counter() - t0
        tuned_path = str(out / "tune" / "tuned.toml")
        write_toml(tuned_path, tuned)

    if "sweep" in args.cases:
        for setting in ("ideal", "limits"):
            if args.resume and f"sweep_{setting}" in summary["cases"]:
                continue
            t0 = time.perf_counter()
            sw = gain_sweep(setting=setting)
            summary["cases"][f"sweep_{setting}"] = sw.to_dict()
            summary["timings"][f"sweep_{setting}_s"] = time.perf_counter() - t0
            write_json(out / "summary.json", summary)

    n = 4 if args.quick else args.n
    for case, (plant, _sched, _) in CASES.items():
        if case not in args.cases:
            continue
        for setting in args.settings:
            saved = out / case / f"benchmark_{plant}_{setting}.json"
            refs_file = out / case / f"refs_{plant}_{setting}.json"
            # a resumed run takes back every row that would be the same (only what changed runs again)
            before = (
                BenchmarkResult.from_dict(json.loads(saved.read_text())) if args.resume and saved.exists() else None
            )
            before_refs = (
                BenchmarkResult.from_dict(json.loads(refs_file.read_text()))
                if before is not None and refs_file.exists()
                else None
            )
            models = dict(trained.get(plant, {}).get(setting, {}))
            models.update(extra_models(args.model, plant, setting))
            t0 = time.perf_counter()
            ref_n = min(args.ref_n, n) if case in args.ref_cases else 0
            res, sub = run_case(
                case,
                setting,
                models=models,
                n=n,
                ref_n=ref_n,
                tuned_path=tuned_path,
                log=log,
                saved=before,
                saved_refs=before_refs,
            )
            if before is not None:
                ran = [c for c in res.controllers if not any(c is o for o in before.controllers)]
                if sub is not None and before_refs is not None:  # (the subset's other rows are res's)
                    ran += [
                        c
                        for c in sub.controllers
                        if c.kind in REFS[1:] and not any(c is o for o in before_refs.controllers)
                    ]
                if not ran and (sub is None) == (before_refs is None):
                    continue  # every row taken back: the case stands as it was
                key = f"{case}_{setting}_rerun_s"
                summary["timings"][key] = summary["timings"].get(key, 0.0) + time.perf_counter() - t0
            else:
                summary["timings"][f"{case}_{setting}_s"] = time.perf_counter() - t0
            (out / case).mkdir(parents=True, exist_ok=True)
            if sub is not None:
                (out / case / "refs").mkdir(parents=True, exist_ok=True)
                write_json(out / case / f"refs_{plant}_{setting}.json", sub.to_dict())
            write_json(saved, res.to_dict())  # last: a case counts as done once its table is saved
            summary["cases"][f"{case}_{setting}"] = res.summary()
            write_json(out / "summary.json", summary)
            log(res.table_markdown())

    if "fine" in args.cases:
        t0 = time.perf_counter()
        fine_path, ends, choices = tune_fine(out, tuned_path, trials=args.trials, log=log)
        ends_fine = {}
        for cell, cell_choices in choices.items():
            plant, setting = cell.split("/")
            fine_tables = tuned_tables(plant, setting, fine_path)
            ends_fine[cell] = {k: on_upper_end(k, fine_tables.get(k, {}), dt=FINE_DT) for k in cell_choices}
        summary["fine_step"] = {
            "dt": FINE_DT,
            "ends": ends,
            "tuned": fine_path,
            "choices": choices,
            "ends_fine": ends_fine,
        }
        for case, (plant, _, _, settings) in FINE_CASES.items():
            for setting in settings:
                if setting not in args.settings:
                    continue
                runs = FINE_N if plant == "b747" else FINE_N // 2
                res = run_fine(out, case, setting, fine_path, n=4 if args.quick else runs, log=log, resume=args.resume)
                summary["cases"][f"{case}_{setting}"] = res.summary()
                log(res.table_markdown())
        summary["timings"]["fine_s"] = summary["timings"].get("fine_s", 0.0) + time.perf_counter() - t0
        write_json(out / "summary.json", summary)

    if "l1-effort" in args.cases:
        t0 = time.perf_counter()
        for setting, res in _results(out / "b747-large").items():
            lstm_rows = [r for r in res.summary() if r["controller"].startswith("ann+")]
            oracle = next((r for r in res.summary() if r["controller"] == "oracle"), None)
            prev = summary["cases"].get(f"l1_effort_{setting}")
            if (
                not lstm_rows
                or oracle is None
                or (
                    args.resume
                    and prev is not None
                    and prev.get("l1_settings", {}) == l1_base("b747", setting, tuned_path)
                )
            ):
                continue
            best = min(lstm_rows, key=lambda r: r["peak_e_y_median"])
            eff = l1_at_effort(
                "b747",
                setting,
                best["peak_dudt_median"],
                [1, 2, 3, 5, 7, 10, 15, 20, 30, 50, 70, 100],
                "paper-test",
                1.0,
                tuned_path,
            )
            summary["cases"][f"l1_effort_{setting}"] = eff
            log(effort_text(setting, best, oracle, eff))
        summary["timings"]["l1_effort_s"] = summary["timings"].get("l1_effort_s", 0.0) + time.perf_counter() - t0
    # the wall time of every step, over the interrupted runs and their resumptions
    summary["timings"]["total_s"] = sum(v for k, v in summary["timings"].items() if k != "total_s")
    write_json(out / "summary.json", summary)
    render(out)
    write_json(
        out / "run.json",
        run_metadata(
            seed=0,
            seeds=args.seeds,
            models=trained,
            extra_models=args.model,
            n=n,
            ref_n=args.ref_n,
            tuned=tuned_path or "lstmac/config/presets/tuned.toml",
            total_s=summary["timings"]["total_s"],
        ),
    )
    if args.docs:
        write_docs(out, args.docs)
    print(f"wrote {out / 'report.md'} in {summary['timings']['total_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
