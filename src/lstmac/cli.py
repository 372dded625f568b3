"""Command line: ``lstmac simulate``, ``train``, ``reproduce``, ``tune``, ``benchmark``, ``sweep``, ``stability`` and ``speed``.

Each command parses its flags, hands them to the library (the config layer, the studies, the
training runs) and prints what came back; the work and its checks live in the library.  Every
user error (bad config, bad expression, diverged simulation, a locked or foreign output
folder...) is reported in one line and exits with status 2; every input is checked before any
work.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import traceback
from collections.abc import Sequence
from contextlib import nullcontext
from pathlib import Path
from typing import Any

import matplotlib
from tqdm import tqdm

from lstmac._errors import ConfigError, LstmacError
from lstmac._jax import configure_cpu_devices
from lstmac.config.assembly import build
from lstmac.config.schema import TRAIN_COMMANDS, config_to_dict, load_config
from lstmac.config.settings import SETTINGS
from lstmac.controllers.registry import kinds, model_kinds, parse_kind
from lstmac.core.budget import MAX_SEED
from lstmac.experiments.benchmark import (
    BENCHMARK_OUTPUTS,
    DEFAULT_PEERS,
    benchmark_files,
    parse_model_specs,
    plan_benchmark,
    run_benchmarks,
    save_benchmark,
)
from lstmac.experiments.tuned import DEFAULT_TUNED, merge_tuned, tuned_tables
from lstmac.experiments.tuning import TUNE_OUTPUTS, plan_tuning, trials_for, tune_all, tuned_from
from lstmac.paper import lyapunov_figure
from lstmac.paper.reproduce import reproduce
from lstmac.paper.stability import StabilityConstants, analyse
from lstmac.speed import run_speed_benchmarks
from lstmac.store.io import atomic_write_text, run_metadata, write_json, write_toml
from lstmac.store.model import load_model, resolve_model_dir, trained_base
from lstmac.store.runfolder import RunFolder, lock_folder
from lstmac.training.runs import experiment_for_training, run_training

__all__ = ["main", "build_parser"]


# ------------------------------------------------------------------ argument types
def _int_type(low: int, high: int | None = None, what: str = "") -> Any:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer{what}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            bound = f"from {low} to {high}" if high is not None else f"at least {low}"
            raise argparse.ArgumentTypeError(f"must be an integer {bound}, got {value}")
        return value

    return parse


_seed = _int_type(0, MAX_SEED)
_positive_int = _int_type(1)


def _float_type(*, positive: bool = False) -> Any:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        if not math.isfinite(value) or (positive and value <= 0):
            raise argparse.ArgumentTypeError(f"must be a {'positive' if positive else 'finite'} number, got {text}")
        return value

    return parse


def _controller_kind(text: str) -> str:
    """argparse type of --controller: registered kinds joined by '+', or baseline."""
    try:
        parse_kind(text)
    except LstmacError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _controller_help() -> str:
    return (
        "controller: baseline, or registered kinds joined by '+' ("
        + ", ".join(kinds())
        + "); default ann; e.g. ann+lstm with --model"
    )


# ------------------------------------------------------------------ config layers
def _overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Turn the simulate/train flags that were given into a config layer (``simulate --solver`` is the
    integrator; ``train --method`` the training method, which ``_train_overrides`` reads)."""
    over: dict[str, Any] = {}

    def put(path: str, value: Any) -> None:
        node = over
        keys = path.split(".")
        for key in keys[:-1]:
            node = node.setdefault(key, {})
        node[keys[-1]] = value

    for flag, path in (
        ("plant", "plant.preset"),
        ("controller", "controller.kind"),
        ("uncertainty", "uncertainty.preset"),
        ("scale", "uncertainty.scale"),
        ("duration", "simulation.duration"),
        ("dt", "simulation.dt"),
        ("seed", "seed"),
        ("setting", "setting"),
        ("solver", "simulation.solver"),
    ):
        if getattr(args, flag, None) is not None:
            put(path, getattr(args, flag))
    if getattr(args, "saturation", False):
        put("actuator.saturation", True)
    if getattr(args, "model", None) is not None:
        put("controller.model", str(args.model))
    return over


def _train_overrides(args: argparse.Namespace) -> dict[str, Any]:
    over = _overrides_from_args(args)
    train: dict[str, Any] = {}
    for flag, key in (
        ("episodes", "episodes"),
        ("method", "method"),
        ("network", "network"),
        ("generator", "generator"),
    ):
        if getattr(args, flag, None) is not None:
            train[key] = getattr(args, flag)
    if getattr(args, "rate_info", False):
        train["rate_info"] = True
    if getattr(args, "init_model", None) is not None:
        train["init_model"] = str(args.init_model)
    if getattr(args, "controller", None) is not None:  # train --controller BASE+NETWORK
        parts = parse_kind(args.controller)
        nets = [p for p in parts if p in model_kinds()]
        if len(parts) != 2 or len(nets) != 1 or parts[1] != nets[0]:
            raise ConfigError(
                f"train --controller takes a base law and a compensator, e.g. cl-mrac+lstm; got {args.controller!r}"
            )
        if getattr(args, "network", None) not in (None, nets[0]):
            raise ConfigError(f"--network {args.network} contradicts --controller {args.controller}")
        train["base"], train["network"] = parts[0], nets[0]
    if train:
        over["train"] = train
    return over


def _fmt(x: Any, digits: int = 4) -> str:
    return "n/a" if x is None else f"{x:.{digits}g}"


def _label(kind: str) -> str:
    names = {"baseline": "baseline", "ann": "ANN only", "ann+lstm": "ANN + LSTM"}
    return names.get(kind, kind)


# ------------------------------------------------------------------ commands
def _base_of_model(cfg: Any, over: dict[str, Any], args: argparse.Namespace) -> Any:
    """A compensator trained over another law than the ANN runs over that law with the values it
    was trained with (the model folder's config.toml), unless the config gives [controller.<base>]."""
    parts = parse_kind(cfg.controller.kind)
    model = cfg.controller.model or next(
        (cfg.controller.component_config(p).model for p in parts if p in model_kinds()), None
    )
    if len(parts) != 2 or parts[0] == "ann" or model is None or parts[0] in (cfg.controller.model_extra or {}):
        return cfg
    found = trained_base(model)
    if found is None or found[0] != parts[0]:
        return cfg
    over.setdefault("controller", {})[parts[0]] = found[1]
    print(f"running {parts[0]} with the values {resolve_model_dir(model)} was trained over")
    return load_config(args.config, over, command="simulate")


def cmd_simulate(args: argparse.Namespace) -> int:
    over = _overrides_from_args(args)
    cfg = _base_of_model(load_config(args.config, over, command="simulate"), over, args)
    exp = build(cfg)
    with lock_folder(args.out):
        t0 = time.perf_counter()
        res = exp.simulator.run(exp.uncertainty, duration=exp.duration, seed=cfg.seed, config=config_to_dict(cfg))
        elapsed = time.perf_counter() - t0
        res.label = _label(cfg.controller.kind)
        met = res.metrics(cfg.metrics.windows, band=cfg.metrics.band, cutoff_hz=cfg.metrics.cutoff_hz)
        out = res.save(args.out, figures=not args.no_figures, metrics=met)
    plant = exp.plant
    print(
        f"simulated {exp.duration:g} s of {plant.name} / {cfg.controller.kind} / {exp.uncertainty.name} "
        f"x{exp.uncertainty.scale:g} in {elapsed:.2f} s (including compilation)"
    )
    for label, win in met["windows"].items():
        parts = []
        for name, unit in zip(plant.error_names[: plant.n_p], plant.error_units):
            key = f"peak_e_{name}_deg" if unit.startswith("rad") else f"peak_e_{name}"
            rkey = key.replace("peak", "rms")
            u = "deg" + unit[3:] if unit.startswith("rad") else unit
            parts.append(f"e_{name}: peak {_fmt(win[key])} rms {_fmt(win[rkey])} {u}")
        print(f"  {label} s: " + "; ".join(parts))
    print(f"wrote {out}/metrics.json, trajectory.csv" + ("" if args.no_figures else ", figures"))
    return 0


def cmd_speed(args: argparse.Namespace) -> int:
    records = run_speed_benchmarks(
        args.only or None,
        full=args.full,
        progress=lambda name: print(f"running {name} ...", file=sys.stderr, flush=True),
    )
    for rec in records:
        ratio = "" if rec["numpy_ratio"] is None else f"   ({rec['numpy_ratio']:.1f}x the naive reference)"
        for key, what in (("compiled_ratio", "the compiled loop's time"), ("stream_ratio", "the weight stream")):
            if rec.get(key) is not None and "numba" not in rec["name"]:
                ratio += f" [{rec[key]:.2f}x {what}]"
        print(f"{rec['name']:40s} {rec['value']:12.4g} {rec['unit']}{ratio}")
    if args.out:
        write_json(args.out, records)
        print(f"wrote {args.out}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    setting = args.setting or ("limits" if args.saturation else None)
    if args.saturation and args.setting not in (None, "limits"):
        raise ConfigError(f"--saturation is the limits setting; it contradicts --setting {args.setting}")
    command = TRAIN_COMMANDS[setting or "ideal"]
    over = _train_overrides(args)
    over.pop("setting", None)  # the setting chooses the preset, which sets the loop's actuator and sensors
    cfg = load_config(args.config, over, command=command)
    base = cfg.train.base
    if base != "ann" and base not in (cfg.controller.model_extra or {}) and cfg.plant.preset is not None:
        # over another law, the compensator trains over that peer at its strongest: its tuned values
        # in this setting (tuned.toml), unless the config gives [controller.<base>]
        values = tuned_tables(cfg.plant.preset, setting or "ideal").get(base, {}).get(base)
        if values:
            over.setdefault("controller", {})[base] = dict(values)
            cfg = load_config(args.config, over, command=command)
            print(
                f"training over {base} with its tuned values for {cfg.plant.preset}, {setting or 'ideal'}: "
                + ", ".join(f"{k} = {v}" for k, v in values.items())
            )
    run = run_training(cfg, args.out, resume=args.resume, progress=not args.quiet)
    sd = run.seeds[0]
    print(
        f"trained seed {sd}: {run.episodes_run} episode(s) in {run.seconds:.1f} s; "
        f"best validation score {run.best_score[0]:.4g} at episode {run.best_episode[0]} "
        "(1 = ANN only; lower is better)"
    )
    if run.model_dirs:
        print(f"model: {run.model_dirs[0]}   log: {Path(args.out) / 'training_log.csv'}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    report = reproduce(
        args.out,
        quick=args.quick,
        seeds=args.seeds,
        resume=args.resume,
        progress=not args.quiet,
        config=args.config,
        saturation=not args.no_saturation,
    )
    print(f"wrote {report}")
    return 0


def _interrupted(command: str, folder: RunFolder, total: int, what: str) -> int:
    done = len(folder.units)
    print(
        f"lstmac {command}: interrupted; {done} of {total} {what} finished and saved in {folder.path}: run the "
        "same command with --resume to do the rest",
        file=sys.stderr,
    )
    return 130


def cmd_benchmark(args: argparse.Namespace) -> int:
    plan = plan_benchmark(
        plant=args.plant,
        settings=list(SETTINGS) if args.setting == "all" else [args.setting],
        controllers=args.controllers,
        schedule=args.schedule,
        scale=args.scale,
        n=args.n,
        seed=args.seed,
        duration=args.duration,
        tuned=args.tuned,
        dt=args.dt,
        models=parse_model_specs(args.model),
    )
    bars: dict[str, Any] = {}

    def progress(setting: str, kind: str, i: int, total: int) -> None:
        if args.quiet:
            return
        bar = bars.get(setting)
        if bar is None:
            for other in bars.values():
                other.close()
            bar = bars[setting] = tqdm(total=total, desc=f"benchmark {plan.plant} {setting}", unit="controller")
        bar.set_postfix_str(kind)
        bar.n = i
        bar.refresh()

    with RunFolder(
        args.out,
        command="benchmark",
        identity=plan.identity(),
        resume=args.resume,
        overwrite=args.overwrite,
        outputs=BENCHMARK_OUTPUTS,
    ) as folder:

        def chunk(setting: str, kind: str, i: int, n: int) -> None:
            if not args.quiet and setting in bars:
                bars[setting].set_postfix_str(f"{kind}: {i}/{n} chunks")
                bars[setting].refresh()

        try:
            with _cluster(args) or nullcontext() as cluster:
                results = run_benchmarks(plan, folder=folder, progress=progress, cluster=cluster, on_chunk=chunk)
        except KeyboardInterrupt:
            return _interrupted("benchmark", folder, len(plan.units()), "controller runs (a controller in a setting)")
        finally:
            for bar in bars.values():
                bar.n = bar.total
                bar.close()
        for res in results:
            print(f"{res.plant} / {res.setting} / {plan.label}: {res.n} runs per controller")
            print(res.table_markdown())
        report = save_benchmark(
            results, args.out, meta={"controllers": plan.controllers, "models": plan.models, "tuned": plan.tuned_source}
        )
        folder.finish(benchmark_files(results))
    if folder.replaced:
        print(f"replaced the earlier run in {args.out} ({len(folder.replaced)} file(s))")
    print(f"wrote {report}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from lstmac.experiments.campaign import load_campaign
    from lstmac.experiments.compare import compare

    load_campaign(args.campaign)  # checked before a cluster starts or a folder is written

    def log(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    try:
        with _cluster(args) or nullcontext() as cluster:
            if cluster is not None:
                log(f"compare on {cluster.n_workers} worker(s) at {cluster.address}")
            report = compare(
                args.campaign, args.out, resume=args.resume, overwrite=args.overwrite, cluster=cluster, log=log
            )
    except KeyboardInterrupt:
        print(
            f"lstmac compare: interrupted; the finished units are saved in {args.out}: run the same command "
            "with --resume to do the rest",
            file=sys.stderr,
        )
        return 130
    print(f"wrote {report}")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    plan = plan_tuning(
        kinds=args.controllers,
        plant=args.plant,
        settings=list(SETTINGS) if args.setting == "all" else [args.setting],
        trials=args.trials,
        seed=args.seed,
        models=parse_model_specs(args.model, several=False),
        merge_into=None if args.merge_into is None else str(args.merge_into),
        dt=args.dt,
        schedules=args.schedules,
    )

    def progress(setting: str, kind: str, i: int, n: int, best: float) -> None:
        if not args.quiet:
            end = "\n" if i == n else ""
            print(
                f"\r{plan.plant} {setting} {kind}: trial {i}/{n}, best J {best:.4f}",
                end=end,
                file=sys.stderr,
                flush=True,
            )

    t0 = time.perf_counter()
    with RunFolder(
        args.out,
        command="tune",
        identity=plan.identity(),
        resume=args.resume,
        overwrite=args.overwrite,
        outputs=TUNE_OUTPUTS,
    ) as folder:
        try:
            with _cluster(args) or nullcontext() as cluster:
                results = tune_all(plan, folder=folder, progress=progress, cluster=cluster)
        except KeyboardInterrupt:
            if not args.quiet:
                print(file=sys.stderr)
            return _interrupted("tune", folder, len(plan.units()), "searches (a kind in a setting)")
        out = Path(args.out)
        tuned = tuned_from(results)
        files = ["tuned.toml", "report.md", "run.json"]
        lines = [f"# lstmac tune: {plan.plant}", ""]
        for res in results:
            name = f"trials_{res.plant}_{res.setting}_{res.kind}.json"
            write_json(out / name, res.to_dict())
            files.append(name)
            lines.append(res.to_markdown())
            print(res.to_markdown())
        write_toml(out / "tuned.toml", tuned)
        atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
        write_json(
            out / "run.json",
            run_metadata(
                seed=plan.seed,
                total_s=time.perf_counter() - t0,
                trials={k: trials_for(k, plan.trials) for k in plan.kinds},
                identity=plan.identity(),
            ),
        )
        folder.finish(files)
    if args.merge_into is not None:
        print(f"merged into {merge_tuned(args.merge_into, tuned)}")
    print(f"wrote {args.out}/tuned.toml, trials_*.json, report.md")
    return 0


def _cluster(args: argparse.Namespace) -> Any:
    """The cluster that --scheduler and --workers name (a context manager), or None for this process."""
    if getattr(args, "scheduler", None) is None and getattr(args, "workers", None) is None:
        return None
    from lstmac.experiments.cluster import Cluster

    return Cluster(args.scheduler, workers=args.workers)


def cmd_sweep(args: argparse.Namespace) -> int:
    from lstmac.experiments.cluster import Cluster
    from lstmac.experiments.sweep import load_sweep, run_sweep, sweep_cells

    spec = load_sweep(args.sweep)
    n = len(sweep_cells(spec))
    where = nullcontext(None) if args.no_cluster else Cluster(args.scheduler, workers=args.workers)
    bar = None if args.quiet else tqdm(total=n, desc="sweep", unit="cell")

    def progress(done: int, total: int, name: str) -> None:
        if bar is not None:
            bar.set_postfix_str(name)
            bar.n = done
            bar.refresh()

    try:
        with where as cluster:
            if cluster is not None and not args.quiet:
                print(f"sweep of {n} cells on {cluster.n_workers} worker(s) at {cluster.address}", file=sys.stderr)
            res = run_sweep(spec, args.out, cluster=cluster, progress=progress, source=Path(args.sweep).read_text())
    finally:
        if bar is not None:
            bar.close()
    print(res.to_markdown())
    print(
        f"wrote {args.out}/results.csv, results.parquet, summary.csv, report.md and figures/ "
        f"({len(res.cells)} cells in {res.seconds:.0f} s)"
    )
    return 0


def cmd_stability(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, _overrides_from_args(args), command="simulate")
    exp = experiment_for_training(cfg)
    u_bar = None
    if args.model is not None:
        comp = load_model(args.model, design=exp.design, dt=cfg.simulation.dt).component
        u_bar = comp.output_bound()
    ann = cfg.controller.ann
    report = analyse(
        exp.design,
        kappa=ann.kappa,
        k_z=ann.k_z,
        activation=ann.activation,
        n_hidden=ann.n_hidden,
        constants=StabilityConstants.from_config(cfg),
        amplitude=exp.reference.band_amplitude(),
        u_lstm_bound=u_bar,
    )
    print(report.text())
    out = Path(args.out)
    data = report.to_dict()
    with lock_folder(out):
        if args.lyapunov:
            data["lyapunov"] = lyapunov_figure(cfg, out / "lyapunov.png")
            print(f"wrote {out / 'lyapunov.png'}")
        write_json(out / "stability.json", data)
    print(f"wrote {out / 'stability.json'}")
    return 0


# ------------------------------------------------------------------ the parser
class _Parser(argparse.ArgumentParser):
    """argparse with its errors in one line, like every other error of the command line."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def _comparison_args(p: argparse.ArgumentParser, *, setting_default: str) -> None:
    """The options that ``benchmark`` and ``tune`` share."""
    p.add_argument("--plant", default="b747", help="plant preset (default b747)")
    p.add_argument(
        "--setting",
        choices=[*SETTINGS, "all"],
        default=setting_default,
        help=f"ideal, limits, real (limits, lag, delay, noise) or all three (default {setting_default})",
    )
    p.add_argument(
        "--model",
        action="append",
        metavar="[SETTING:]KIND=DIR[,DIR...]",
        help="trained model folders for a compensator kind (lstm=DIR, gru=DIR); repeatable. benchmark: "
        "several folders (or a training folder with seed-<s>/model, e.g. runs/paper/train) run the "
        "row once per model and give the median over them with the seeds' spread; limits:lstm=DIR "
        "gives the models of one setting",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out (its finished units are kept: the result is that of an uninterrupted run)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace the run that --out holds (its files are deleted first)"
    )
    p.add_argument(
        "--dt",
        type=_float_type(positive=True),
        default=0.01,
        help="step size (default 0.01 s; tune: the searched ranges of the rates and of L1's bandwidth "
        "scale with 0.01/dt, the step that RK4 integrates faithfully)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--out", type=Path, required=True, help="output folder")


def _cluster_args(p: argparse.ArgumentParser, *, local_default: bool = True) -> None:
    """--scheduler and --workers: where the work runs (lstmac.experiments.cluster; docs/cluster.md)."""
    where = "default: a local cluster" if local_default else "default: this process; --workers N: a local cluster"
    p.add_argument("--scheduler", metavar="ADDRESS", help=f"run on a running Dask scheduler, tcp://HOST:PORT ({where})")
    p.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="the local cluster's worker processes (default one per core); with --scheduler, the workers to wait for",
    )


def build_parser() -> argparse.ArgumentParser:
    common = _Parser(add_help=False)
    common.add_argument("--debug", action="store_true", help="show the traceback of an error")
    parser = _Parser(prog="lstmac", description="LSTM-augmented neural-network adaptive control.", parents=[common])
    sub = parser.add_subparsers(dest="command", required=True)

    def add(*args: Any, **kwargs: Any) -> argparse.ArgumentParser:
        return sub.add_parser(*args, parents=[common], **kwargs)

    sim = add(
        "simulate",
        help="simulate one closed loop and write metrics, trajectory and figures",
        description="Simulate one closed loop. Defaults: the paper's b747 ANN-only test on paper-test "
        "(lstmac/config/presets/simulate.toml); a plant preset brings its own experiment (--plant "
        "wing-rock: lstmac/config/presets/wing_rock.toml). A config file sets everything the flags set, "
        "and more; flags override the file.",
    )
    sim.add_argument("--config", type=Path, help="TOML config file (see docs/configuration.md)")
    sim.add_argument("--plant", help="plant preset: b747 (default) or wing-rock, each with its experiment")
    sim.add_argument("--controller", type=_controller_kind, help=_controller_help())
    sim.add_argument(
        "--uncertainty",
        help="uncertainty preset: paper-train, paper-test (default), wing-rock-train, wing-rock-test or none",
    )
    sim.add_argument("--scale", type=_float_type(), help="uncertainty scale (default 1.0)")
    sim.add_argument(
        "--duration",
        type=_float_type(positive=True),
        help="seconds (default: the end of the schedule, 110 s for paper-test)",
    )
    sim.add_argument("--dt", type=_float_type(positive=True), help="step size (default 0.01 s)")
    sim.add_argument("--solver", choices=["rk4", "euler"], help="the integrator (default rk4)")
    sim.add_argument("--seed", type=_seed, help="seed of the ANN's initial weights (default 0)")
    sim.add_argument("--saturation", action="store_true", help="turn on the plant preset's actuator limits")
    sim.add_argument(
        "--setting",
        choices=list(SETTINGS),
        help="a comparison setting: ideal, limits, or real (limits plus the plant's actuator lag, "
        "transport delay and sensor noise; docs/benchmark.md)",
    )
    sim.add_argument(
        "--model", type=Path, help="trained compensator model folder (for --controller ann+lstm or ann+gru)"
    )
    sim.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sim.add_argument("--out", type=Path, required=True, help="output folder")
    sim.set_defaults(func=cmd_simulate)

    speed = add(
        "speed",
        aliases=["bench"],
        help="measure speed against a plain NumPy loop (alias: bench)",
        description="Speed benchmarks: us per closed-loop step, rollouts per second, seconds per training "
        "episode, each with its ratio to a NumPy loop of the same model.",
    )
    speed.add_argument("--out", type=Path, help="write the records as JSON")
    speed.add_argument(
        "--full",
        action="store_true",
        help="also run the long benchmarks (the full reproduction, default and reproduce_fast; "
        "reproduce_reference, the 600-episode recipe, runs with --only)",
    )
    speed.add_argument("--only", nargs="*", help="run only these benchmarks")
    speed.set_defaults(func=cmd_speed)

    tr = add(
        "train",
        help="train the LSTM compensator in closed loop",
        description="Normalise, then train the LSTM in the closed loop on f_train (scales alternating 0.2 / 2, "
        "k_lstm ramp, Adam with the paper's settings). Defaults: lstmac/config/presets/train.toml (the "
        "plant's own preset with --plant: train_wing_rock.toml) and docs/training.md. Writes "
        "DIR/model/, training_log.csv, learning_curve.png, checkpoints.",
    )
    tr.add_argument("--config", type=Path, help="TOML config file (its [train] table sets the training)")
    tr.add_argument("--plant", help="plant preset: b747 (default) or wing-rock, each with its training preset")
    tr.add_argument("--episodes", type=_positive_int, help="training episodes (default 600; 120 with --saturation)")
    tr.add_argument("--seed", type=_seed, help="training seed (default 0)")
    tr.add_argument(
        "--method",
        choices=["recipe", "paper", "differentiable"],
        help="recipe (default), the paper's plain method, or differentiable (the closed loop's tracking "
        "cost, its gradient through the whole loop, the actuator's clips with a surrogate)",
    )
    tr.add_argument(
        "--saturation", action="store_true", help="train with the plant's actuator limits (= --setting limits)"
    )
    tr.add_argument(
        "--setting",
        choices=list(SETTINGS),
        help="train in a comparison setting: ideal (train.toml), limits (train_saturation.toml) or real "
        "(train_real.toml: limits, lag, delay, noise and the ANN gains ann+lstm runs with there)",
    )
    tr.add_argument("--rate-info", action="store_true", help="feed the rate-saturation flag to the LSTM")
    tr.add_argument(
        "--init-model",
        type=Path,
        help="warm start from a trained model folder (e.g. the LSTM trained "
        "without limits, for --saturation --rate-info)",
    )
    tr.add_argument("--network", choices=["lstm", "gru"], help="the compensator's network (default lstm, paper)")
    tr.add_argument(
        "--generator",
        type=_int_type(0, 1000),
        metavar="N",
        help="episodes also run on N schedules of the Monte Carlo generator's train split (never its "
        "test split), in rotation with the training schedule's scales (default 0)",
    )
    tr.add_argument(
        "--controller",
        help="the base law and the compensator, e.g. cl-mrac+lstm (default ann+lstm, the "
        "paper's): the compensator is trained over that law, with its values from "
        "[controller.<base>] (train.base)",
    )
    tr.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.add_argument("--out", type=Path, required=True, help="output folder")
    tr.set_defaults(func=cmd_train)

    rep = add(
        "reproduce",
        help="reproduce the paper: normalisation, training, every evaluation and figure, report.md",
        description="Run the whole paper: normalisation, training of N seeds, the small/large f_test evaluations, "
        "the saturation study, the frequency roles and the stability report; write DIR/report.md.",
    )
    rep.add_argument("--out", type=Path, required=True, help="output folder")
    rep.add_argument("--quick", action="store_true", help="a small version (few episodes, 2 seeds) for smoke tests")
    rep.add_argument("--seeds", type=_int_type(1, 64), default=None, help="training seeds (default 3; 2 with --quick)")
    rep.add_argument("--config", type=Path, help="config overriding lstmac/config/presets/reproduce.toml")
    rep.add_argument("--resume", action="store_true", help="continue interrupted training in --out")
    rep.add_argument("--no-saturation", action="store_true", help="skip the saturation study")
    rep.add_argument("--quiet", action="store_true", help="no progress bars")
    rep.set_defaults(func=cmd_reproduce)

    bm = add(
        "benchmark",
        help="every controller on the same schedules and metrics, in one setting (Monte Carlo)",
        description="Run each controller on N random uncertainty schedules (the generator's test split; "
        "docs/benchmark.md) or on a preset schedule, batched, in the ideal, limits or real setting; "
        "write the table (markdown, JSON, CSV), box plots, the peak error against the total variation "
        f"of u and report.md. Tuned values come from {DEFAULT_TUNED} (or --tuned). Each finished "
        "controller is saved as it finishes: --resume continues an interrupted benchmark.",
    )
    _comparison_args(bm, setting_default="limits")
    bm.add_argument(
        "--controllers",
        nargs="+",
        type=_controller_kind,
        help="controller kinds (default: " + " ".join(DEFAULT_PEERS) + ", and ann+lstm / ann+gru "
        "when --model lstm=DIR / gru=DIR is given)",
    )
    bm.add_argument(
        "--n", type=_positive_int, help="runs per controller (default 200 random schedules; 1 for a preset)"
    )
    bm.add_argument("--seed", type=_seed, default=0, help="the generator's seed (default 0)")
    bm.add_argument("--schedule", default="random", help="random (default) or a preset: paper-test, wing-rock-test...")
    bm.add_argument("--scale", type=_float_type(), default=1.0, help="scale of a preset schedule (default 1)")
    bm.add_argument(
        "--duration",
        type=_float_type(positive=True),
        help="seconds per run (default 60 for random schedules, the schedule's length for a preset)",
    )
    bm.add_argument("--tuned", type=Path, help=f"tuned values TOML (default {DEFAULT_TUNED})")
    _cluster_args(bm, local_default=False)
    bm.set_defaults(func=cmd_benchmark)

    tu = add(
        "tune",
        help="tune the peer controllers on the training schedules (Optuna)",
        description="An Optuna search per controller kind, plant and setting, on the plant's training schedule at "
        "the training scales only (lstmac.experiments.tuning; docs/benchmark.md). Writes DIR/tuned.toml "
        "(the table lstmac benchmark --tuned reads), every trial as JSON, report.md, run.json. Each "
        "finished search is saved as it finishes: --resume continues an interrupted tune.",
    )
    _comparison_args(tu, setting_default="all")
    _cluster_args(tu, local_default=False)
    tu.add_argument(
        "--controllers",
        nargs="+",
        default=["ann", "mrac", "cl-mrac", "l1"],
        help="kinds to tune (default: ann mrac cl-mrac l1; also deep-mrac, lb-lstm)",
    )
    tu.add_argument(
        "--trials",
        type=_int_type(1, 10_000),
        default=None,
        help="trials per kind and setting (default 30 per searched dimension, at most 10000)",
    )
    tu.add_argument("--seed", type=_seed, default=0, help="the sampler's seed (default 0)")
    tu.add_argument(
        "--schedules",
        choices=["paper", "generator"],
        default="paper",
        help="the objective's schedules: paper (default: the plant's training schedule at the setting's "
        "two training scales) or generator (8 schedules of the Monte Carlo generator's train split, "
        "where the baseline and the canceller hold)",
    )
    tu.add_argument(
        "--merge-into",
        type=Path,
        help="also merge the results into this tuned TOML (e.g. "
        "src/lstmac/config/presets/tuned.toml); checked before the search",
    )
    tu.set_defaults(func=cmd_tune)

    cp = add(
        "compare",
        help="a comparison campaign: training chains, every controller and the bounds, its report",
        description="Run a campaign file (lstmac.experiments.campaign; the project's own in campaigns/): its "
        "training chains, every controller on every case in every setting, the bounds on the Monte Carlo "
        "subset, and DIR/report.md, which names the campaign file and its SHA-256. Each finished unit is saved "
        "as it finishes: --resume continues an interrupted campaign with the same tables. With --scheduler or "
        "--workers the independent units of each stage run on a Dask cluster.",
    )
    cp.add_argument("campaign", type=Path, help="the campaign file (TOML)")
    cp.add_argument("--out", type=Path, required=True, help="output folder")
    cp.add_argument(
        "--resume", action="store_true", help="continue the campaign in --out (its finished units are kept)"
    )
    cp.add_argument("--overwrite", action="store_true", help="replace the run that --out holds")
    _cluster_args(cp, local_default=False)
    cp.add_argument("--quiet", action="store_true", help="no progress output")
    cp.set_defaults(func=cmd_compare)

    sw = add(
        "sweep",
        help="a sweep of config values over seeds, each cell trained and evaluated, on a Dask cluster",
        description="Run every cell of a sweep file (axes over config keys, grid or random, the seeds, what each "
        "cell evaluates: lstmac.experiments.sweep, docs/cluster.md) on a Dask cluster: by default a local "
        "one, one worker process per core. Writes DIR/cells/<cell>/ (a run folder each), results.csv, "
        "results.parquet, summary.csv, a figure per axis and report.md. A restarted sweep skips the "
        "finished cells and resumes the others from their checkpoints.",
    )
    sw.add_argument("sweep", type=Path, help="the sweep file (TOML)")
    sw.add_argument("--out", type=Path, required=True, help="output folder")
    _cluster_args(sw)
    sw.add_argument("--no-cluster", action="store_true", help="run the cells one after the other in this process")
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    st = add(
        "stability",
        help="Theorem 1: constants, ultimate bounds and whether the assumptions hold",
        description="Compute P, lambda_min(Q), C_0, C_1, C_2, q_0, q_1, the ultimate bounds on |e| and |Z_tilde|_F, "
        "and check k_z > C_2 and the lambda_min(Q) condition, for a configuration (default: the paper's "
        "b747 settings, with the documented b747 constants of docs/stability.md). Known constants: "
        "[stability] eps_N, b_x, C_m and [controller.ann] W_M, V_M in the config.",
    )
    st.add_argument("--config", type=Path, help="TOML config file")
    st.add_argument("--model", type=Path, help="trained LSTM model folder (for the bound u_bar_lstm of Remark 8)")
    st.add_argument("--lyapunov", action="store_true", help="also plot V(t) along the ANN-only large test")
    st.add_argument("--out", type=Path, required=True, help="output folder")
    st.set_defaults(func=cmd_stability)

    return parser


def _process_setup() -> None:
    """What the command line sets for its process (the library never does it on import):
    one XLA CPU device per core, and matplotlib's file-only backend."""
    matplotlib.use("Agg")
    configure_cpu_devices()


def _check_out(args: argparse.Namespace) -> None:
    """Check ``--out`` before any work: a folder that is writable (``speed``: a writable file path)."""
    out = getattr(args, "out", None)
    if out is None:
        return
    out = Path(out)
    if args.command in ("speed", "bench"):
        if out.is_dir():
            raise ConfigError(f"--out {out} is a folder; speed writes one JSON file")
        folder = out.parent if str(out.parent) else Path(".")
    else:
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out} is a file, not a folder")
        folder = out
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".lstmac-write-test-{id(args)}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"cannot write to {folder}: {exc.strerror or exc}") from None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; every error is one line on stderr and a non-zero exit (``--debug``: the traceback).

    Exit status: 0 done, 2 a user error (bad input, a failed run: an :class:`LstmacError`),
    1 an internal error (a bug: please report it with the ``--debug`` traceback), 130 interrupted.
    """
    _process_setup()
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a bad flag (one line, status 2) or --help (status 0)
        return int(exc.code or 0) if isinstance(exc.code, int) or exc.code is None else 2
    debug = bool(getattr(args, "debug", False))
    try:
        _check_out(args)
        return int(args.func(args) or 0)
    except LstmacError as exc:
        if debug:
            traceback.print_exc()
        print(f"lstmac {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lstmac {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line, the traceback with --debug
        if debug:
            traceback.print_exc()
        print(
            f"lstmac {args.command}: internal error: {type(exc).__name__}: {_one_line(exc)} "
            "(rerun with --debug for the traceback)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
