"""Command line: ``lstmac simulate``, ``train``, ``reproduce``, ``tune``, ``benchmark``, ``compare``, ``sweep``,
``stability`` and ``speed``: the parser.

This module parses the flags (their types and ranges checked here) and calls the subcommand's
handler in :mod:`lstmac.commands`, which hands them to the library and prints what came back.  Every
user error (bad config, bad expression, diverged simulation, a locked or foreign output folder...)
is reported in one line and exits with status 2; every input is checked before any work.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

from lstmac._errors import ConfigError, LstmacError
from lstmac._jax import configure_cpu_devices
from lstmac.commands import (  # noqa: F401
    cmd_benchmark,
    cmd_compare,
    cmd_models,
    cmd_reproduce,
    cmd_simulate,
    cmd_speed,
    cmd_stability,
    cmd_sweep,
    cmd_train,
    cmd_tune,
)
from lstmac.config.settings import SETTINGS
from lstmac.controllers.registry import kinds, parse_kind
from lstmac.core.budget import MAX_SEED
from lstmac.experiments.benchmark import (
    DEFAULT_PEERS,
)
from lstmac.experiments.tuned import DEFAULT_TUNED
from lstmac.store.io import git_revision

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
    tuned = sim.add_mutually_exclusive_group()
    tuned.add_argument(
        "--tuned",
        type=Path,
        help=f"with --setting: the tuned values TOML the controller runs at (default {DEFAULT_TUNED}, "
        "as benchmark and train use it)",
    )
    tuned.add_argument(
        "--untuned",
        action="store_true",
        help="with --setting: run the controller at its defaults, not its tuned values",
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
    cp.add_argument(
        "--reuse",
        type=Path,
        action="append",
        default=[],
        metavar="DIR",
        help="another campaign's run folder: its peers' and bounds' units on a case of the same name and spec, "
        "in a setting of this campaign and with the values this campaign gives them, are taken instead of "
        "run (the report names the folder and its git revision); may be given more than once",
    )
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

    md = add(
        "models",
        help="list the learned controllers that ship with lstmac (run them with --model NAME)",
        description="The learned controllers that ship with lstmac: each name with its controller kind, "
        "plant, setting, the campaign row it is the best of, the command that trained it and its "
        "fingerprint (SHA-256 over its models' weights). lstmac simulate --model NAME runs its first "
        "seed's model; lstmac benchmark --model NAME --setting SETTING runs its row once per seed's model.",
    )
    md.add_argument("--json", action="store_true", help="a JSON list of objects (name, kind, plant, setting, ...)")
    md.set_defaults(func=cmd_models)

    return parser


def _process_setup() -> None:
    """What the command line sets for its process (the library never does it on import):
    one XLA CPU device per core, matplotlib's file-only backend, and the git revision its run
    folders record, read before any work (:func:`lstmac.store.io.git_revision`)."""
    matplotlib.use("Agg")
    configure_cpu_devices()
    git_revision()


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
        try:
            folder.mkdir(parents=True, exist_ok=True)  # a file's folder
        except OSError as exc:
            raise ConfigError(f"cannot write to {folder}: {exc.strerror or exc}") from None
    else:
        if out.exists() and not out.is_dir():
            raise ConfigError(f"--out {out} is a file, not a folder")
        folder = out
    # the folder is made by the command when it writes: here only the nearest folder that exists is probed,
    # so that a command refused before any work leaves no folder behind
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"cannot write to {folder}: {existing} is a file")
    try:
        probe = existing / f".lstmac-write-test-{os.getpid()}-{id(args)}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"cannot write to {folder}: {exc.strerror or exc}") from None


def _leave_as_found(args: argparse.Namespace, existed: bool) -> None:
    """After a failed command: an output folder it made and left empty is taken away again."""
    out = getattr(args, "out", None)
    if out is None or existed or args.command in ("speed", "bench"):
        return
    from lstmac.store.io import remove_if_empty

    remove_if_empty(out)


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
    existed = getattr(args, "out", None) is not None and Path(args.out).exists()
    try:
        _check_out(args)
        code = int(args.func(args) or 0)
        if code:
            _leave_as_found(args, existed)
        return code
    except LstmacError as exc:
        _leave_as_found(args, existed)
        if debug:
            traceback.print_exc()
        print(f"lstmac {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _leave_as_found(args, existed)
        print(f"lstmac {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line, the traceback with --debug
        _leave_as_found(args, existed)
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
