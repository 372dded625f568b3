"""What each subcommand of the command line does (lstmac.cli parses, then calls one of these).

Each cmd_<name>(args) hands the parsed flags to the library (the config layer, the studies, the
training runs, the campaigns) and prints what came back; the work and its checks live in the library."""

from __future__ import annotations

import argparse
import json
import sys
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from tqdm import tqdm

from lstmac._errors import ConfigError
from lstmac.config.assembly import build
from lstmac.config.schema import (
    TRAIN_COMMANDS,
    chosen_plant,
    config_to_dict,
    load_config,
    plant_experiment,
    read_config_file,
)
from lstmac.config.settings import SETTINGS
from lstmac.controllers.registry import model_kinds, parse_kind
from lstmac.core.units import display_unit, is_angle
from lstmac.experiments.benchmark import (
    BENCHMARK_OUTPUTS,
    DEFAULT_PEERS,
    benchmark_files,
    parse_model_specs,
    plan_benchmark,
    run_benchmarks,
    save_benchmark,
    shipped_rows,
)
from lstmac.experiments.tuned import DEFAULT_TUNED, merge_tuned, tuned_tables
from lstmac.experiments.tuning import TUNE_OUTPUTS, plan_tuning, trials_for, tune_all, tuned_from
from lstmac.paper import lyapunov_figure
from lstmac.paper.reproduce import reproduce
from lstmac.paper.stability import StabilityConstants, analyse
from lstmac.speed import run_speed_benchmarks
from lstmac.store.io import atomic_write_text, run_metadata, write_json, write_toml
from lstmac.store.model import load_model, resolve_model_dir, trained_base
from lstmac.store.runfolder import RunFolder, lock_folder, read_units, refuse_foreign
from lstmac.store.shipped import shipped_model, shipped_models
from lstmac.training.runs import experiment_for_training, run_training


# ------------------------------------------------------------------ config layers
def overrides_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """Turn the simulate/train flags that were given into a config layer (``simulate --solver`` is the
    integrator; ``train --method`` the training method, which ``train_overrides`` reads)."""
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
        shipped = None if Path(args.model).exists() else shipped_model(str(args.model))
        if shipped is None and not Path(args.model).exists():
            known = ", ".join(m.name for m in shipped_models()) or "none yet"
            raise ConfigError(
                f"--model {args.model}: no such model folder, and no shipped model of that name "
                f"(shipped: {known}; lstmac models lists them)"
            )
        if shipped is not None:  # a shipped model: its first seed, as the kind, plant and setting it ships for
            put("controller.model", str(shipped.folders[0]))
            for flag, path, value in (
                ("controller", "controller.kind", shipped.kind),
                ("plant", "plant.preset", shipped.plant),
                ("setting", "setting", shipped.setting),
            ):
                given = getattr(args, flag, None)
                if given is not None and given != value:
                    raise ConfigError(
                        f"--model {args.model} is the shipped {shipped.kind} of {shipped.plant} in the "
                        f"{shipped.setting} setting: --{flag} {given} does not fit it (drop --{flag})"
                    )
                put(path, value)
    return over


def train_overrides(args: argparse.Namespace) -> dict[str, Any]:
    over = overrides_from_args(args)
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
def _simulate_config(args: argparse.Namespace, over: dict[str, Any]) -> tuple[Any, dict[str, Any] | None, str]:
    """The config of ``lstmac simulate``: in a comparison setting the controller runs at its tuned values for
    the plant and setting (as in ``benchmark`` and ``train``; ``--tuned FILE``, ``--untuned``), under
    what the config file and the flags give.  Returns the config, its base layer and a line that says
    which values the controller runs with."""
    cfg = load_config(args.config, over, command="simulate")
    kind = cfg.controller.kind
    untuned, tuned_file = getattr(args, "untuned", False), getattr(args, "tuned", None)
    if untuned and tuned_file is not None:
        raise ConfigError("--tuned and --untuned contradict each other: give one")
    if cfg.setting is None:
        if tuned_file is not None or untuned:
            raise ConfigError(
                f"{'--tuned' if tuned_file is not None else '--untuned'} needs --setting: the tuned values are "
                "per comparison setting"
            )
        peers = [c for c in parse_kind(kind) if c not in ("ann", *model_kinds())]
        if not peers:  # the paper's ANN (and compensator) at the experiment's values
            return cfg, None, ""
        return cfg, None, f"{kind} at its defaults (no --setting: the tuned values are per comparison setting)"
    if not parse_kind(kind):
        return cfg, None, ""
    if untuned:
        return cfg, None, f"{kind} at its defaults (--untuned)"
    plant = cfg.plant.preset
    tables = (tuned_tables(plant, cfg.setting, tuned_file).get(kind) or {}) if plant else {}
    where = tuned_file or DEFAULT_TUNED
    if not tables:
        return cfg, None, f"{kind} at its defaults ({where} has no {plant} {cfg.setting} values for it)"
    given_file = read_config_file(args.config) if args.config else {}
    base = plant_experiment(chosen_plant([given_file, over]), "simulate")
    ctrl = dict(base.get("controller", {}))
    for comp, values in tables.items():
        ctrl[comp] = {**dict(ctrl.get(comp, {})), **dict(values)}
    base = {**base, "controller": ctrl}
    cfg = load_config(args.config, over, base=base)
    shown = "; ".join(
        f"{comp} " + ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in values.items())
        for comp, values in tables.items()
    )
    given = [c for c in tables if c in given_file.get("controller", {})]
    note = f" (the config file's [controller.{'], ['.join(given)}] on top)" if given else ""
    return cfg, base, f"{kind} at its tuned values of {plant} {cfg.setting} from {where}: {shown}{note}"


def _base_of_model(cfg: Any, over: dict[str, Any], args: argparse.Namespace, base: dict[str, Any] | None = None) -> Any:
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
    return (
        load_config(args.config, over, command="simulate")
        if base is None
        else load_config(args.config, over, base=base)
    )


def cmd_simulate(args: argparse.Namespace) -> int:
    over = overrides_from_args(args)
    cfg, base, values = _simulate_config(args, over)
    cfg = _base_of_model(cfg, over, args, base)
    if args.model is not None and not any(p in model_kinds() for p in parse_kind(cfg.controller.kind)):
        raise ConfigError(
            f"--model {args.model} is a learned compensator, and controller {cfg.controller.kind!r} has none: "
            f"give --controller with one of {', '.join(sorted(model_kinds()))} (e.g. ann+lstm, or lstm alone)"
        )
    if values:
        print(values)
    exp = build(cfg)
    refuse_foreign(args.out, "simulate")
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
            key = f"peak_e_{name}_deg" if is_angle(unit) else f"peak_e_{name}"
            rkey = key.replace("peak", "rms")
            u = display_unit(unit)[1]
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
    over = train_overrides(args)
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
    where = _cluster(args)  # its address and workers checked before any work
    controllers = args.controllers
    rows = shipped_rows(args.model)
    if controllers is None and rows:  # the peers and the shipped rows
        controllers = [*DEFAULT_PEERS[:2], *rows, *DEFAULT_PEERS[2:]]
    plan = plan_benchmark(
        plant=args.plant,
        settings=list(SETTINGS) if args.setting == "all" else [args.setting],
        controllers=controllers,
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
            with where or nullcontext() as cluster:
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
    where = _cluster(args)  # its address and workers checked before any work
    from lstmac.experiments.campaign import load_campaign
    from lstmac.experiments.compare import compare

    load_campaign(args.campaign)  # checked before a cluster starts or a folder is written
    for src in args.reuse:  # read before any work: a folder that cannot give units is named at once
        read_units(src, "compare")

    def log(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    try:
        with where or nullcontext() as cluster:
            if cluster is not None:
                log(f"compare on {cluster.n_workers} worker(s) at {cluster.address}")
            report = compare(
                args.campaign,
                args.out,
                resume=args.resume,
                overwrite=args.overwrite,
                cluster=cluster,
                log=log,
                reuse=args.reuse,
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
    where = _cluster(args)  # its address and workers checked before any work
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
            with where or nullcontext() as cluster:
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
    from lstmac.experiments.sweep import load_sweep, plan_cell, run_sweep, sweep_cells

    if args.no_cluster and (args.workers is not None or args.scheduler is not None):
        flag = "--workers" if args.workers is not None else "--scheduler"
        raise ConfigError(f"{flag} names a cluster, and --no-cluster runs the cells here: give one of them")
    spec = load_sweep(args.sweep)
    cells = sweep_cells(spec)
    for cell in cells:  # every cell checked (its axes reach it, its values valid) before the cluster starts
        plan_cell(spec, cell)
    n = len(cells)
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
    tables = [f for f in res.written if not f.startswith("figures/")]
    figures = "" if len(tables) == len(res.written) else " and figures/"
    print(f"wrote {args.out}/{', '.join(tables)}{figures} ({len(res.cells)} cells in {res.seconds:.0f} s)")
    for name, why in res.not_written.items():
        print(f"did not write {name}: {why}", file=sys.stderr)
    return 0


def cmd_stability(args: argparse.Namespace) -> int:
    cfg = load_config(args.config, overrides_from_args(args), command="simulate")
    exp = experiment_for_training(cfg)
    u_bar = None
    if args.model is not None:  # a folder, or a shipped model's first seed (overrides_from_args)
        comp = load_model(cfg.controller.model or args.model, design=exp.design, dt=cfg.simulation.dt).component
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


def cmd_models(args: argparse.Namespace) -> int:
    models = [m.to_dict() for m in shipped_models()]
    if args.json:
        print(json.dumps(models, indent=2))
        return 0
    if not models:
        print("no learned controllers ship with this lstmac yet (train them: docs/training.md)")
        return 0
    for m in models:
        print(
            f"{m['name']}: {m['kind']} on {m['plant']}, {m['setting']} setting, {m['seeds']} seed(s); "
            f"the best row {m['row']!r} of `{m['command']}`; fingerprint {m['fingerprint'][:16]}"
        )
    return 0
