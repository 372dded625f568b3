"""Training runs with their folders, checkpoints and resume (``lstmac train``).

``run_training`` writes into its output folder:

* ``normalisation.json``: the LSTM input constants (reused on ``--resume``);
* ``checkpoint/``: the training state every ``checkpoint_every`` episodes (atomic);
* per seed: ``model/`` (or ``seed-<s>/model/``), ``training_log.csv`` and
  ``learning_curve.png``;
* ``config.toml`` (resolved) and ``run.json`` (seed, version, git revision).
"""

from __future__ import annotations

import csv
import dataclasses
import hashlib
import io
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lstmac._errors import CheckpointError, ConfigError
from lstmac._jax import jax
from lstmac.config.assembly import Experiment, build
from lstmac.config.schema import Config, config_to_dict, dump_config
from lstmac.config.settings import default_sampling
from lstmac.config.training import DIFFERENTIABLE_FIELDS, LATER_DEFAULTS, TrainConfig, TrainHyperparams
from lstmac.controllers.compensator import Compensator, input_widths
from lstmac.controllers.networks import NETWORKS
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.budget import check_seed
from lstmac.core.plots import plot_learning_curves, save_figure
from lstmac.core.simulator import Simulator
from lstmac.core.uncertainty import get_uncertainty
from lstmac.store.io import atomic_write_text, read_json, run_metadata, to_jsonable, write_json
from lstmac.store.model import (
    load_checkpoint,
    load_model,
    read_checkpoint_meta,
    save_checkpoint,
    save_model,
)
from lstmac.store.runfolder import lock_folder, refuse_foreign
from lstmac.training.normalisation import Normalisation, normalisation_constants
from lstmac.training.trainer import Trainer

__all__ = ["run_training", "TrainingRun", "hyperparams_from_config", "experiment_for_training"]


def hyperparams_from_config(train: TrainConfig, dt: float, compensator: Any = None) -> TrainHyperparams:
    """Resolve the pydantic training config (:meth:`TrainHyperparams.from_config`), with the inputs and the
    residual's position of the trained compensator's table (``compensator``: its validated config)."""
    hp = TrainHyperparams.from_config(train, dt)
    inputs = getattr(compensator, "inputs", None)
    position = getattr(compensator, "position", None)
    if inputs is None and position is None:
        return hp
    return dataclasses.replace(hp, inputs=tuple(inputs or ()), position=position or "measured")


@dataclass
class TrainingRun:
    """What :func:`run_training` produced."""

    out: Path
    seeds: list[int]
    model_dirs: list[Path]
    logs: dict[int, list[dict]]
    normalisation: Normalisation
    seconds: float
    episodes_run: int
    best_episode: list[int]
    best_score: list[float]


def _fingerprint(cfg: Config, seeds: Sequence[int], nrm: Normalisation) -> dict[str, Any]:
    data = config_to_dict(cfg)
    data.get("train", {}).pop("episodes", None)  # a resumed run may be extended
    data.get("train", {}).pop("checkpoint_every", None)
    if data.get("train", {}).get("method") != "differentiable":  # settings another method never reads
        for name in DIFFERENTIABLE_FIELDS:
            data["train"].pop(name, None)
    for name, value in LATER_DEFAULTS.items():  # so that the runs written before they existed resume
        if data.get("train", {}).get(name) == value:
            data["train"].pop(name)
    data.pop("seed", None)
    # the sampling as it runs: a run of the stage sampling (every run before it existed) keeps its fingerprint
    sampling = cfg.simulation.sampling or default_sampling(cfg.setting)
    data.get("simulation", {}).pop("sampling", None)
    if sampling != "stage":
        data.setdefault("simulation", {})["sampling"] = sampling
    return {"config": data, "seeds": list(seeds), "normalisation": nrm.to_dict()}


def _finished(
    out: Path,
    ckpt: Path,
    fingerprint: dict[str, Any],
    hp: TrainHyperparams,
    seeds: Sequence[int],
    seed_folders: bool,
    normalisation: Normalisation,
    design: ClosedLoopDesign,
    dt: float,
    t_start: float,
) -> TrainingRun | None:
    """The run of a folder whose training finished (checkpoint at the last episode, every model
    folder loads), or None when there is training left to do."""
    meta = read_checkpoint_meta(ckpt, fingerprint=fingerprint)
    if int(meta.get("episode", 0)) < hp.episodes:
        return None
    dirs = [(out / f"seed-{sd}" if seed_folders else out) / "model" for sd in seeds]
    try:
        for d in dirs:
            load_model(d, design=design, dt=dt)
    except CheckpointError:
        return None  # redo the end of the run: the models are rewritten from the checkpoint
    # JSON holds NaN (no validation that episode) as null: the log reads as the training wrote it
    log = [{k: (math.nan if v is None else v) for k, v in row.items()} for row in meta.get("log", [])]
    logs = {sd: [r for r in log if r["seed"] == sd] for sd in seeds}
    try:  # the time the training took when it ran (run.json), else the sum of its episodes
        trained_s = float(read_json(out / "run.json")["seconds"])
    except (OSError, ValueError, KeyError, TypeError):
        trained_s = float(sum(r.get("seconds", 0.0) for r in logs[seeds[0]]))
    return TrainingRun(
        out,
        list(seeds),
        dirs,
        logs,
        normalisation,
        trained_s,
        0,
        [int(x) for x in meta["best_episode"]],
        [float("inf") if x is None else float(x) for x in meta["best_score"]],
    )


def _normalisation_settings(cfg: Config, exp: Experiment, hp: TrainHyperparams) -> dict[str, Any]:
    """What the normalisation constants depend on: reused from a folder only when all of it matches."""
    d = exp.design
    return {
        "runs": cfg.train.normalisation_runs,
        "seed": cfg.seed,
        "uncertainty": cfg.train.uncertainty,
        "duration": hp.duration,
        "dt": cfg.simulation.dt,
        "ann": cfg.controller.ann.model_dump(mode="json"),
        **({} if cfg.train.base == "ann" else {"base": {cfg.train.base: _base_values(cfg)}}),
        **({} if hp.plain_inputs else {"inputs": list(hp.input_names), "position": hp.position}),
        "plant": {"A_p": d.plant.A_p.tolist(), "B_p": d.plant.B_p.tolist(), "C_p": d.plant.C_p.tolist()},
        "K": d.K.tolist(),
        "reference": cfg.reference.model_dump(mode="json"),
    }


def _net_digest(nets: Sequence[Any] | None) -> str | None:
    if nets is None:
        return None
    h = hashlib.sha256()
    for net in nets:
        for leaf in jax.tree.leaves(net):
            h.update(np.asarray(leaf).tobytes())
    return h.hexdigest()


def _write_log(path: Path, rows: list[dict]) -> None:
    if not rows:
        return
    keys = list(dict.fromkeys(k for row in rows for k in row))  # rows of a resumed older run may lack a column
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=keys, restval="")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def _learning_curve(path: Path, logs: dict[int, list[dict]], title: str) -> None:
    curves = {
        f"seed {sd}": {k: np.array([r[k] for r in rows], dtype=float) for k in ("episode", "loss", "val_score")}
        for sd, rows in logs.items()
        if rows
    }
    if curves:
        save_figure(plot_learning_curves(curves, title=title), path)


def init_model_dirs(path: str | Path, seeds: Sequence[int]) -> list[Path]:
    """The warm-start model of each seed: one model folder for every seed, or, from a training
    folder of several seeds (``seed-<s>/model``, e.g. ``lstmac reproduce``'s ``train/``), each
    seed's own.

    Raises:
        CheckpointError: a seed that such a folder has no model for.
    """
    p = Path(path)
    if not p.is_dir():
        what = "is not a folder" if p.exists() else "does not exist"
        raise CheckpointError(f"the init model (--init-model, [train] init_model) {p} {what}")
    if (p / "model.json").exists() or (p / "model" / "model.json").exists() or not any(p.glob("seed-*/model")):
        return [p] * len(seeds)
    missing = [s for s in seeds if not (p / f"seed-{s}" / "model").is_dir()]
    if missing:
        have = sorted(d.parent.name for d in p.glob("seed-*/model"))
        raise CheckpointError(
            f"--init-model {p} holds the models of {', '.join(have)}, none for seed(s) {', '.join(map(str, missing))}"
        )
    return [p / f"seed-{s}" / "model" for s in seeds]


def experiment_for_training(cfg: Config) -> Experiment:
    """The design, base law (``[train] base``, the ANN by default) and actuator of a training config
    (the controller kind is ignored)."""
    return build(cfg.model_copy(update={"controller": cfg.controller.model_copy(update={"kind": cfg.train.base})}))


def _base_values(cfg: Config) -> Any:
    """The base law's resolved values (what its training depends on); none for the baseline alone."""
    if cfg.train.base == "baseline":
        return {}
    return cfg.controller.component_config(cfg.train.base).model_dump(mode="json")


def input_probe(design: ClosedLoopDesign, hp: TrainHyperparams, dt: float) -> Compensator:
    """A compensator of the training's inputs that records its raw input (the normalisation runs carry it
    at k_lstm = 0); its network and constants are placeholders."""
    inputs = hp.input_names
    widths = input_widths(inputs, design.n, design.plant.m)
    n_norm = sum(w for name, w in widths.items() if name != "flag")
    net = NETWORKS[hp.network].create(sum(widths.values()), 2, design.plant.m, key=jax.random.PRNGKey(0))
    return Compensator(
        net,
        -np.ones(n_norm),
        np.ones(n_norm),
        k_lstm=0.0,
        inputs=inputs,
        design=design,
        dt=dt,
        position=hp.position,
        record_input=True,
    )


def run_training(
    cfg: Config,
    out: str | Path,
    *,
    seeds: Sequence[int] | None = None,
    resume: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    seed_folders: bool | None = None,
    normalisation: Normalisation | None = None,
    init_from: Sequence[Any] | None = None,
) -> TrainingRun:
    """Normalise, train (all seeds concurrently), checkpoint, and write the model folders.

    Arguments:
        cfg: the resolved config (``cfg.train`` holds the training settings).
        out: output folder.
        seeds: training seeds (default ``[cfg.seed]``).
        resume: continue from ``out/checkpoint`` (the result equals an uninterrupted run).
        progress: show the progress bar.
        stop_after: stop after this many episodes (used to test resume).
        seed_folders: write ``seed-<s>/`` sub-folders (default: when there are several seeds).
        normalisation: reuse these constants instead of computing them.
        init_from: warm-start networks, one per seed (default: ``cfg.train.init_model``, or Glorot).

    Raises:
        CheckpointError: ``out`` already holds a run and ``resume`` is off, or the checkpoint
            does not match this configuration.
    """
    with lock_folder(out):  # one writer at a time (a second process is refused at once)
        return _run_training(
            cfg,
            Path(out),
            seeds=seeds,
            resume=resume,
            progress=progress,
            stop_after=stop_after,
            seed_folders=seed_folders,
            normalisation=normalisation,
            init_from=init_from,
        )


def _run_training(
    cfg: Config,
    out: Path,
    *,
    seeds: Sequence[int] | None,
    resume: bool,
    progress: bool,
    stop_after: int | None,
    seed_folders: bool | None,
    normalisation: Normalisation | None,
    init_from: Sequence[Any] | None,
) -> TrainingRun:
    t_start = time.perf_counter()
    out = Path(out)
    seeds = [cfg.seed] if seeds is None else [check_seed(s, "a training seed") for s in seeds]
    seed_folders = len(seeds) > 1 if seed_folders is None else seed_folders
    refuse_foreign(out, "train")  # a folder of another command is never written into
    ckpt = out / "checkpoint"
    if (ckpt / "state.json").exists() and not resume:
        raise CheckpointError(
            f"{out} already holds a training run; pass --resume to continue it, or choose another --out"
        )
    resume = resume and (ckpt / "state.json").exists()  # --resume with nothing to resume starts fresh
    exp = experiment_for_training(cfg)
    dt = cfg.simulation.dt
    hp = hyperparams_from_config(cfg.train, dt, cfg.controller.component_config(cfg.train.network))
    train_unc = get_uncertainty(cfg.train.uncertainty, exp.plant.state_names, m=exp.plant.m)
    ann = exp.components[0] if exp.components else None  # None: the compensator over the baseline alone
    # everything that can be refused is checked before any work or any file is written
    if hp.keep_start and (not hp.keep_best or (init_from is None and cfg.train.init_model is None)):
        raise ConfigError(
            "[train] keep_start scores the warm start's weights: it needs keep_best = true and a warm "
            "start (an init model)"
        )
    if init_from is None and cfg.train.init_model is not None:
        inits = [load_model(path, design=exp.design, dt=dt) for path in init_model_dirs(cfg.train.init_model, seeds)]
        init_from = [m.component.net for m in inits]
        if normalisation is None:
            # a warm start keeps the input scaling that its network was trained with
            stored = [m.meta.get("normalisation") or {} for m in inits]
            keys = ("e_min", "e_max", "runs", "seed", "uncertainty")
            if all(all(k in d for k in keys) for d in stored) and all(d == stored[0] for d in stored):
                normalisation = Normalisation.from_dict(stored[0])
    nrm_path = out / "normalisation.json"
    nrm_settings = _normalisation_settings(cfg, exp, hp)
    if normalisation is None and nrm_path.exists():
        stored = read_json(nrm_path)
        if to_jsonable(stored.get("settings")) == to_jsonable(nrm_settings):
            normalisation = Normalisation.from_dict(stored)
        elif resume:
            raise CheckpointError(
                f"{nrm_path} was computed for other settings than this run's; resume with the "
                "same configuration, or start a new --out folder"
            )
    out.mkdir(parents=True, exist_ok=True)
    if normalisation is None:
        # without actuator limits in every variant: the error ranges of the ANN loop on f_train
        ann_sim = Simulator(exp.design, [] if ann is None else [ann], dt=dt)
        normalisation = normalisation_constants(
            ann_sim,
            train_unc,
            runs=cfg.train.normalisation_runs,
            duration=hp.duration,
            seed=cfg.seed,
            probe=None if hp.plain_inputs else input_probe(exp.design, hp, dt),
        )
    fingerprint = {**_fingerprint(cfg, seeds, normalisation), "init_from": _net_digest(init_from)}
    if resume:  # a finished run is not redone: its model folders are checked and returned
        done = _finished(out, ckpt, fingerprint, hp, seeds, seed_folders, normalisation, exp.design, dt, t_start)
        if done is not None:
            return done
    trainer = Trainer(
        exp.design,
        ann,
        normalisation if not hp.plain_inputs else (normalisation.e_min, normalisation.e_max),
        train_unc,
        hp,
        seeds,
        actuator=exp.actuator,
        dt=dt,
        init_from=init_from,
        sensors=exp.simulator.sensors,
        sampling=exp.simulator.sampling,
    )
    state = trainer.init_state()
    if resume:  # a refused resume writes nothing
        state = load_checkpoint(ckpt, state, fingerprint=fingerprint)
        state.params = [trainer.place(p, i) for i, p in enumerate(state.params)]
        state.opt_state = [trainer.place(o, i) for i, o in enumerate(state.opt_state)]
        state.best_params = [trainer.place(p, i) for i, p in enumerate(state.best_params)]
        state.average = [trainer.place(p, i) for i, p in enumerate(state.average)]
    write_json(nrm_path, {**normalisation.to_dict(), "settings": nrm_settings})
    dump_config(cfg, out / "config.toml")
    start_episode = state.episode
    # the time before a resume is the checkpoint's (a lower bound where it did not carry its time)
    before_s, before_measured = state.seconds, state.seconds_measured

    def on_checkpoint(st: Any) -> None:
        st.seconds = before_s + time.perf_counter() - t_start
        save_checkpoint(ckpt, st, fingerprint=fingerprint)

    state = trainer.train(state, progress=progress, on_checkpoint=on_checkpoint, stop_after=stop_after)
    state.seconds = before_s + time.perf_counter() - t_start
    save_checkpoint(ckpt, state, fingerprint=fingerprint)
    logs = {sd: [r for r in state.log if r["seed"] == sd] for sd in seeds}
    model_dirs = []
    finished = state.episode >= hp.episodes
    for i, sd in enumerate(seeds):
        folder = out / f"seed-{sd}" if seed_folders else out
        folder.mkdir(parents=True, exist_ok=True)
        _write_log(folder / "training_log.csv", logs[sd])
        _learning_curve(folder / "learning_curve.png", {sd: logs[sd]}, f"Learning curve, seed {sd}")
        if finished:
            comp = trainer.component(trainer.final_params(state)[i], 1.0)
            training = {
                "episodes": state.episode,
                "best_episode": int(state.best_episode[i]),
                "best_val_score": float(state.best_score[i]),
                "method": cfg.train.method,
                "base": cfg.train.base,
                "settings": hp.__dict__,
            }
            save_model(
                folder / "model",
                comp,
                design=exp.design,
                dt=dt,
                seed=sd,
                normalisation=normalisation.to_dict(),
                config=config_to_dict(cfg),
                training=training,
            )
            model_dirs.append(folder / "model")
    this_s = time.perf_counter() - t_start
    seconds = before_s + this_s
    timing: dict[str, Any] = {"seconds": seconds}
    if resume:  # seconds: the whole training's, over every invocation
        timing.update(seconds_this_invocation=this_s, seconds_before_resume_measured=before_measured)
    write_json(
        out / "run.json",
        run_metadata(
            seeds[0] if len(seeds) == 1 else None,
            seeds=seeds,
            episodes=state.episode,
            resumed_from=start_episode if resume else None,
            **timing,
        ),
    )
    return TrainingRun(
        out,
        seeds,
        model_dirs,
        logs,
        normalisation,
        seconds,
        state.episode - start_episode,
        [int(x) for x in state.best_episode],
        [float(x) for x in state.best_score],
    )
