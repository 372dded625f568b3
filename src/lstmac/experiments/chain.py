"""The staged training chain: ideal, then limits, then real, each stage warm-started from the last.

Every learned row of every comparison is trained by :func:`train_chain`, one model per training seed:

1. **ideal**: the reproduction's recipe (``config/presets/reproduce.toml``; wing rock's
   ``train_wing_rock.toml``) over the base law, without limits, at the chain's network size
   (``[chain.train] hidden_size``): the common start of every method;
2. **limits**, then **real**: a stage per setting, warm-started from the previous stage's model of the
   same method and seed, on the setting's training preset (:data:`lstmac.config.schema.TRAIN_COMMANDS`:
   ``train_saturation.toml``, ``train_real.toml``), rate-informed.  With ``ideal`` among the settings,
   an ideal stage from the pretraining too (constant learning rate 1e-3, a 15-episode ramp).

The methods of a stage:

* ``supervised``: the paper's target (-f_tilde).  With ``episodes=None`` the presets' recipe exactly
  (the benchmark's learned rows, ``ann+lstm`` and ``ann+gru``); with ``episodes`` that many episodes
  with a ramp of at most 15;
* ``differentiable``: the closed loop's tracking cost, its gradient through the whole loop, on
  f_train's scales and ``generator`` schedules of the Monte Carlo generator's train split;
* ``warm``: half the episodes supervised, then half differentiable;
* ``fine``: the supervised model of the setting, then ``episodes`` differentiable episodes from it,
  without the k_lstm ramp (twice the budget);
* ``differentiable-ftrain``: as differentiable, on f_train alone.

A differentiable stage keeps its best-validation weights from its first check on, and the weights it
starts from are a candidate too (``keep_start``): a stage never hands on a model worse, on its own
validation, than the one it was given (measured before this rule: a warm chain's differentiable stage kept
a model of median peak e_q 0.046 deg/s where its supervised stage had 0.022, ideal, paper-test x 0.1).

The reproduction's saturation study (:mod:`lstmac.paper.saturation`) is the limits stage of the
presets' recipe over the reproduction's models: it trains through :func:`recipe_stage`, as this chain does.

The base law runs with its tuned values of the setting (``tuned.toml``; the ideal stage with the
limits' values); the ANN with the preset's gains.  Each stage's folder resumes its own training from its
checkpoint (:func:`lstmac.training.runs.run_training`), so an interrupted chain repeats no episode.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lstmac._errors import ConfigError
from lstmac.config.schema import PLANT_EXPERIMENTS, TRAIN_COMMANDS, experiment_defaults, load_config
from lstmac.config.settings import SETTINGS
from lstmac.config.training import quick_overrides, saturation_quick_overrides
from lstmac.experiments.tuned import tuned_tables

if TYPE_CHECKING:
    from lstmac.config.schema import Config
    from lstmac.training.normalisation import Normalisation
    from lstmac.training.runs import TrainingRun

__all__ = [
    "METHODS",
    "ALL_METHODS",
    "BASES",
    "Chain",
    "chain_presets",
    "recipe_stage",
    "train_chain",
    "training_seconds",
]

#: the training methods compared by default
METHODS = ("supervised", "differentiable", "warm")
#: every method the chain knows
ALL_METHODS = (*METHODS, "differentiable-ftrain", "fine")
#: the ``[chain.train]`` values that shape the network: the pretraining takes them too
NETWORK_SHAPE = ("hidden_size", "precision")
#: the base laws a compensator can train over ("baseline": the compensator alone over the LQR)
BASES = ("ann", "cl-mrac", "l1", "mrac", "baseline")


def chain_presets(plant: str) -> dict[str, str]:
    """The training preset of each stage of a plant's chain: the reproduction's recipe (ideal), then
    the setting's training preset (limits, real)."""
    if plant not in PLANT_EXPERIMENTS:
        raise ConfigError(f"no training presets for plant {plant!r}; known: {', '.join(PLANT_EXPERIMENTS)}")
    per = PLANT_EXPERIMENTS[plant]
    return {"ideal": per["reproduce"], **{s: per[TRAIN_COMMANDS[s]] for s in ("limits", "real")}}


@dataclass(frozen=True)
class Chain:
    """One training chain: a base law, a network and a method, over the seeds.

    Arguments:
        plant: plant preset.
        base: the base law the compensator trains over (``ann``, ``cl-mrac``, ``l1``, ``mrac``), or
            ``baseline``: the compensator alone, its target the whole f.
        network: ``lstm`` or ``gru``.
        method: one of :data:`ALL_METHODS`.
        seeds: training seeds (one model each).
        settings: the settings whose models are wanted (their stages, and the stages before them).
        episodes: episodes per setting stage (None: the presets' recipe; ``supervised`` only).
        generator: generator train-split schedules in rotation (differentiable stages).
        train: more ``[train]`` values of every stage (``scales``, ...).
        differentiable: more ``[train]`` values of the differentiable stages (``lr``, ``surrogate``,
            ``val_generator``, ...).
        inputs: the compensator's inputs (``[controller.<network>] inputs``; () for the paper's error,
            the rate flag added after them in the limits and real stages).
        position: the actuator position the residual subtracts (``measured`` or ``modelled``).
        quick: a smoke test's budget.
    """

    plant: str = "b747"
    base: str = "ann"
    network: str = "lstm"
    method: str = "supervised"
    seeds: tuple[int, ...] = (0, 1, 2)
    settings: tuple[str, ...] = SETTINGS
    episodes: int | None = None
    generator: int = 8
    train: Mapping[str, Any] | None = None
    differentiable: Mapping[str, Any] | None = None
    inputs: tuple[str, ...] = ()
    position: str = "measured"
    quick: bool = False

    def __post_init__(self) -> None:
        if self.base not in BASES:
            raise ConfigError(f"unknown base law {self.base!r}; known: {', '.join(BASES)}")
        if self.method not in ALL_METHODS:
            raise ConfigError(f"unknown training method {self.method!r}; known: {', '.join(ALL_METHODS)}")
        if self.episodes is None and self.method != "supervised":
            raise ConfigError(f"the {self.method} method needs its episodes per stage (episodes = N)")
        if self.episodes is not None and (isinstance(self.episodes, bool) or int(self.episodes) < 1):
            raise ConfigError(f"episodes must be a positive integer, got {self.episodes!r}")
        unknown = [s for s in self.settings if s not in SETTINGS]
        if unknown or not self.settings:
            raise ConfigError(f"unknown settings {unknown}; known: {', '.join(SETTINGS)}")
        chain_presets(self.plant)
        if self.inputs:
            from lstmac.controllers.compensator import check_inputs

            check_inputs(list(self.inputs))
            if "flag" in self.inputs:
                raise ConfigError("the chain adds the rate flag itself (in the limits and real stages): drop 'flag'")
        if self.position not in ("measured", "modelled"):
            raise ConfigError(f"the residual's position must be 'measured' or 'modelled', got {self.position!r}")

    @property
    def kind(self) -> str:
        """The controller kind of its rows (``ann+lstm``; ``lstm`` over the baseline alone)."""
        return self.network if self.base == "baseline" else f"{self.base}+{self.network}"

    @property
    def label(self) -> str:
        """Its rows' name: the kind, then the method where it is not the presets' recipe, the inputs where
        they are not the paper's, a modelled actuator position, and the hidden units where ``train`` gives
        them (``lstm (warm, residual+error, 32 hidden)``)."""
        recipe = self.method == "supervised" and self.episodes is None
        parts = [] if recipe else [self.method]
        if self.inputs and tuple(self.inputs) != ("error",):
            parts.append("+".join(self.inputs))
            if "residual" in self.inputs and self.position != "measured":
                parts.append(self.position)
        if self.train and "hidden_size" in self.train:
            parts.append(f"{self.train['hidden_size']} hidden")
        return self.kind if not parts else f"{self.kind} ({', '.join(parts)})"

    def input_layer(self) -> dict[str, Any]:
        """The config layer of the compensator's inputs (none for the paper's)."""
        if not self.inputs:
            return {}
        return {"controller": {self.network: {"inputs": list(self.inputs), "position": self.position}}}


def _base_values(base: str, setting: str, plant: str) -> dict[str, Any]:
    """The config layers that put the compensator over ``base`` with its tuned values of ``setting``."""
    if base in ("ann", "baseline"):
        return {}
    values = tuned_tables(plant, setting).get(base, {}).get(base)
    if not values:
        raise ConfigError(f"tuned.toml has no {plant} {setting} values for {base}")
    return {"controller": {base: dict(values)}}


def _controller_layer(chain: Chain, setting: str) -> dict[str, Any]:
    """The ``[controller]`` tables of a stage: the base law's tuned values and the compensator's inputs."""
    tables = {**_base_values(chain.base, setting, chain.plant).get("controller", {})}
    tables.update(chain.input_layer().get("controller", {}))
    return {"controller": tables} if tables else {}


def training_seconds(folder: str | Path) -> float:
    """A training folder's own time (its run.json: the first run's, whichever process takes it back)."""
    try:
        return float(json.loads((Path(folder) / "run.json").read_text())["seconds"])
    except (OSError, KeyError, ValueError, TypeError):
        return float("nan")


def _train(
    cfg: Any,
    folder: Path,
    seeds: Sequence[int],
    *,
    normalisation: Any,
    init_from: Any,
    progress: bool,
    resume: bool = True,
):
    from lstmac.store.model import load_model
    from lstmac.training.runs import experiment_for_training, run_training

    run = run_training(
        cfg,
        folder,
        seeds=list(seeds),
        resume=resume,
        progress=progress,
        seed_folders=True,
        normalisation=normalisation,
        init_from=init_from,
    )
    exp = experiment_for_training(cfg)
    nets = [load_model(d, design=exp.design, dt=cfg.simulation.dt).component.net for d in run.model_dirs]
    return run, nets


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder``: its size and modification time (what a write would change)."""
    return {
        str(f.relative_to(folder)): (f.stat().st_size, f.stat().st_mtime_ns) for f in folder.rglob("*") if f.is_file()
    }


def _pretraining_state(cand: Path, mine: str, seeds: Sequence[int], episodes: int) -> str:
    """Where another chain's pretraining folder stands against this chain's (its resolved config ``mine``):
    ``"finished"``, ``"training"`` (the same config and seeds, not finished yet), ``"other"`` (another
    config or other seeds) or ``"absent"`` (no config written yet)."""
    try:
        config = (cand / "config.toml").read_text()
    except OSError:
        return "absent"
    if config != mine:
        return "other"
    try:
        if json.loads((cand / "run.json").read_text())["seeds"] != list(seeds):
            return "other"
        done = json.loads((cand / "checkpoint" / "state.json").read_text())["episode"] >= episodes and all(
            (cand / f"seed-{s}" / "model" / "model.json").exists() for s in seeds
        )
    except (OSError, ValueError, KeyError, TypeError):  # written as it starts: not yet there
        return "training"
    return "finished" if done else "training"


def _last_change(folder: Path) -> float:
    """The latest modification time of ``folder`` and the files under it (0 where none can be read)."""
    import os

    latest = 0.0
    for where, _dirs, files in os.walk(folder):
        for name in (".", *files):
            try:
                latest = max(latest, os.stat(os.path.join(where, name)).st_mtime)
            except OSError:
                continue
    return latest


def _await_pretraining(
    mine: str,
    seeds: Sequence[int],
    episodes: int,
    waiting: Sequence[str | Path],
    log: Callable[[str], None] | None,
    *,
    appear: float = 120.0,
    quiet: float | None = None,
    poll: float = 1.0,
) -> None:
    """Wait while an earlier chain of this chain's pretraining group trains the pretraining this chain would
    (its folder in ``waiting``), so that this chain copies it when it is finished instead of training the same
    weights beside it.  A folder is given up (and this chain trains its own, as without the wait) when it
    has not appeared within ``appear`` seconds, holds another config or other seeds, or has not changed for
    ``quiet`` seconds (default: the stall time, ``LSTMAC_STALL_SECONDS``)."""
    import time

    from lstmac._threads import stall_seconds

    quiet = stall_seconds() if quiet is None else quiet
    for cand in map(Path, waiting):
        start = time.monotonic()
        said = False
        while True:
            state = _pretraining_state(cand, mine, seeds, episodes)
            if state in ("finished", "other"):
                break
            now = time.monotonic()
            if state == "absent" and now - start > appear:
                break
            if state == "training":
                if time.time() - _last_change(cand) > quiet:
                    if log is not None:
                        log(f"the pretraining in {cand} has not changed for {quiet:.0f} s: training this chain's own")
                    break
                if not said and log is not None:
                    log(f"waiting for the pretraining in {cand} (another chain's, the same config and seeds)")
                    said = True
            time.sleep(poll)


def _take_pretraining(
    cfg: Config,
    folder: Path,
    seeds: Sequence[int],
    pretrained: Sequence[str | Path],
    log: Callable[[str], None] | None,
    waiting: Sequence[str | Path] = (),
) -> Path | None:
    """Copy into ``folder`` a finished pretraining of ``pretrained`` whose resolved config and seeds are this
    one's (another chain's over the same base law and network): the same training, so the same weights to
    the bit.  Those of ``waiting`` (the earlier chains of this chain's group, started before it) are waited
    for while they train (:func:`_await_pretraining`).  Returns the folder copied, or None (``folder``
    already started, none is the same, or the one that is changed while it was copied: then this chain
    trains its own)."""
    import shutil
    import tempfile

    from lstmac.config.schema import config_to_dict
    from lstmac.store.io import toml_text

    if folder.exists() or not pretrained:
        return None
    mine = toml_text(config_to_dict(cfg))
    if waiting:
        _await_pretraining(mine, seeds, cfg.train.episodes, waiting, log)
    for cand in map(Path, pretrained):
        if _pretraining_state(cand, mine, seeds, cfg.train.episodes) != "finished":
            continue
        folder.parent.mkdir(parents=True, exist_ok=True)
        part = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.taking-"))
        try:
            before = _files(cand)
            shutil.copytree(cand, part, dirs_exist_ok=True)
            if _files(cand) != before:  # written to meanwhile (its training extended): not a finished copy
                raise OSError(f"{cand} changed while it was copied")
            (part / "taken_from.json").write_text(json.dumps({"folder": str(cand)}) + "\n")
            part.rename(folder)  # whole or not at all; run_training takes it back, its fingerprint checked
        except (OSError, shutil.Error):
            shutil.rmtree(part, ignore_errors=True)
            continue
        if log is not None:
            log(f"pretraining {folder} taken from {cand} (the same config and seeds)")
        return cand
    return None


def recipe_stage(
    ideal_cfg: Config,
    preset: str,
    folder: str | Path,
    *,
    seeds: Sequence[int],
    normalisation: Normalisation | None,
    init_from: Sequence[Any],
    train: Mapping[str, Any] | None = None,
    controller: Mapping[str, Any] | None = None,
    keep_controller: bool = True,
    resume: bool = True,
    progress: bool = False,
) -> tuple[Config, TrainingRun, list[Any]]:
    """A stage of the presets' recipe after the ideal training: the training preset ``preset``
    rate-informed, at the ideal training's network size and precision, warm-started from its networks
    (``train`` over all three).

    The chain's limits and real stages (:func:`train_chain`), and the reproduction's saturation study
    (:func:`lstmac.paper.saturation.saturation_study`), train through it.

    Arguments:
        ideal_cfg: the ideal training's resolved config (its seed, plant and baseline are kept).
        preset: the stage's training preset (``train_saturation``, ``train_real``, ...).
        folder: the stage's training folder (one ``seed-<s>/model`` per seed).
        seeds: the training seeds, one model each.
        normalisation: the ideal training's normalisation constants (shared by every stage).
        init_from: the networks the stage starts from, one per seed.
        train: more ``[train]`` values (a smoke test's budget, the network, ...).
        controller: the ``[controller]`` layer (the base law's tuned values, the compensator's inputs).
        keep_controller: run the ideal training's controller tables (its ANN); otherwise the preset's.
        resume: continue the stage's training from its checkpoint (else a folder that holds a run is refused).
        progress: show the training's progress bar.

    Returns:
        ``(the stage's resolved config, its training run, the trained networks, one per seed)``.
    """
    layer: dict[str, Any] = {
        "train": {
            "hidden_size": ideal_cfg.train.hidden_size,
            "precision": ideal_cfg.train.precision,
            "rate_info": True,
            **dict(train or {}),
        },
        **dict(controller or {}),
    }
    scfg = load_config(None, layer, base=experiment_defaults(preset))
    keep: dict[str, Any] = {"seed": ideal_cfg.seed, "plant": ideal_cfg.plant, "baseline": ideal_cfg.baseline}
    if keep_controller:
        keep["controller"] = ideal_cfg.controller
    scfg = scfg.model_copy(update=keep)
    run, nets = _train(
        scfg, Path(folder), seeds, normalisation=normalisation, init_from=init_from, progress=progress, resume=resume
    )
    return scfg, run, nets


def train_chain(
    chain: Chain,
    root: str | Path,
    *,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
    pretrained: Sequence[str | Path] = (),
    waiting: Sequence[str | Path] = (),
) -> dict[str, Any]:
    """Train one chain (or take its finished stages back) under ``root``.

    Arguments:
        chain: what to train.
        root: the folder of the chain's stages (``root/<stage>/`` per setting, ``stage-<j>`` for a method
            of two stages).
        progress: show each training's progress bar.
        log: called with a line as each stage finishes.
        pretrained: other chains' pretraining folders (``<chain>/ideal``): one whose resolved config and
            seeds are this chain's pretraining's is copied instead of trained again (the same weights).
        waiting: those of ``pretrained`` that earlier chains train, started before this one: while one of
            them trains this chain's pretraining, the chain waits for it and copies it.

    Returns:
        ``{"models": {setting: [model folder per seed]}, "seconds": {stage: seconds}}``.
    """
    root = Path(root)
    presets = chain_presets(chain.plant)
    small = {**quick_overrides()["train"], "duration": 10.0} if chain.quick else {}
    seconds: dict[str, float] = {}
    extra_train = dict(chain.train or {})
    if chain.method == "supervised" and chain.episodes is None:
        return _recipe_chain(chain, root, presets, progress=progress, log=log, pretrained=pretrained, waiting=waiting)
    # the network's shape is the chain's in every stage, the pretraining's too (a stage warm-starts from it)
    shape = {k: extra_train[k] for k in NETWORK_SHAPE if k in extra_train}
    ideal_over = {
        "train": {**small, "network": chain.network, "base": chain.base, **shape},
        **_controller_layer(chain, "limits"),
    }
    cfg = load_config(None, ideal_over, base=experiment_defaults(presets["ideal"]))
    _take_pretraining(cfg, root / "ideal", chain.seeds, pretrained, log, waiting)
    ideal, ideal_nets = _train(cfg, root / "ideal", chain.seeds, normalisation=None, init_from=None, progress=progress)
    seconds["ideal"] = training_seconds(ideal.out)
    out: dict[str, list[str]] = {}
    methods = ["supervised", "fine"] if chain.method == "fine" else [chain.method]
    supervised_nets: dict[str, list] = {}
    episodes = int(chain.episodes or 0)
    for method in methods:
        prev = ideal_nets
        for setting in SETTINGS:
            if setting not in chain.settings and not (setting == "limits" and "real" in chain.settings):
                continue
            before = prev  # the ideal stage starts from the pretraining and leaves the chain as it is
            train = {
                **small,
                "hidden_size": cfg.train.hidden_size,
                "precision": cfg.train.precision,
                "network": chain.network,
                "rate_info": setting != "ideal",
                "base": chain.base,
                **extra_train,
            }
            if setting == "ideal":  # the other stages' optimiser: constant 1e-3, a 15-episode ramp
                train.update(lr=1e-3, lr_schedule="constant", ramp_episodes=15)
            if chain.quick:
                train["episodes"] = max(2, episodes)
            over = {"train": train, **_controller_layer(chain, setting)}
            keep = {"seed": cfg.seed, "plant": cfg.plant, "baseline": cfg.baseline}
            if chain.base == "ann" and setting in ("ideal", "limits"):  # the ideal training's ANN
                keep["controller"] = cfg.controller
            stages = {
                "supervised": [("recipe", episodes, 0)],
                "differentiable": [("differentiable", episodes, chain.generator)],
                "differentiable-ftrain": [("differentiable", episodes, 0)],
                "warm": [("recipe", episodes // 2, 0), ("differentiable", episodes - episodes // 2, chain.generator)],
                "fine": [("differentiable", episodes, chain.generator)],
            }[method]
            seconds[f"{method}_{setting}"] = 0.0
            if method == "fine":  # from the supervised model of this setting, without a ramp
                prev = supervised_nets[setting]
            for j, (how, n_ep, gen) in enumerate(stages):
                extra: dict[str, Any] = {"ramp_episodes": min(15, n_ep)} if how == "recipe" else {}
                if how == "differentiable":  # keeps the model it starts from unless it validates better
                    given = dict(chain.differentiable or {})
                    extra.update(keep_best=True, keep_best_from=0, **given)
                    extra.setdefault("keep_start", bool(extra["keep_best"]))
                if method == "fine":
                    extra["ramp_episodes"] = 0
                layer = {"train": {**train, "method": how, "episodes": n_ep, "generator": gen, **extra}}
                scfg = load_config(None, {**over, **layer}, base=experiment_defaults(presets[setting]))
                scfg = scfg.model_copy(update=keep)
                where = root / method / setting / (f"stage-{j}" if len(stages) > 1 else "")
                run, prev = _train(
                    scfg, where, chain.seeds, normalisation=ideal.normalisation, init_from=prev, progress=progress
                )
                seconds[f"{method}_{setting}"] += training_seconds(run.out)
            if method == "supervised":
                supervised_nets[setting] = prev
            if setting == "ideal":
                prev = before
            if setting in chain.settings and method == chain.method:
                out[setting] = [str(d) for d in run.model_dirs]
            if log is not None:
                log(f"{chain.plant} {chain.label}: {method} {setting} trained or found")
    return {"models": out, "seconds": seconds}


def _recipe_chain(
    chain: Chain,
    root: Path,
    presets: Mapping[str, str],
    *,
    progress: bool,
    log: Callable[[str], None] | None,
    pretrained: Sequence[str | Path] = (),
    waiting: Sequence[str | Path] = (),
) -> dict[str, Any]:
    """The presets' recipe: the reproduction's training (ideal), then each setting's training preset
    rate-informed, warm-started from the previous stage (limits keeps the ideal training's ANN; real its
    preset's ANN gains, those its rows run with)."""
    small = quick_overrides()["train"] if chain.quick else {}
    over: dict[str, Any] = {"train": {**small, "network": chain.network, **dict(chain.train or {})}}
    if chain.base != "ann":
        over["train"]["base"] = chain.base
    over.update(_controller_layer(chain, "limits"))
    cfg = load_config(None, over, base=experiment_defaults(presets["ideal"]))
    _take_pretraining(cfg, root / "ideal", chain.seeds, pretrained, log, waiting)
    ideal, prev = _train(cfg, root / "ideal", chain.seeds, normalisation=None, init_from=None, progress=progress)
    out = {"ideal": [str(d) for d in ideal.model_dirs]}
    seconds = {"ideal": training_seconds(ideal.out)}
    train = {
        **(saturation_quick_overrides() if chain.quick else {}),
        "network": chain.network,
        **dict(chain.train or {}),
    }
    if chain.base != "ann":
        train["base"] = chain.base
    for setting in ("limits", "real"):
        if setting not in chain.settings and not (setting == "limits" and "real" in chain.settings):
            continue
        _, run, prev = recipe_stage(
            cfg,
            presets[setting],
            root / setting,
            seeds=chain.seeds,
            normalisation=ideal.normalisation,
            init_from=prev,
            train=train,
            controller=_controller_layer(chain, setting),
            keep_controller=setting == "limits",  # the ANN of the ideal training; real keeps its preset's gains
            progress=progress,
        )
        out[setting] = [str(d) for d in run.model_dirs]
        seconds[setting] = training_seconds(run.out)
        if log is not None:
            log(f"{chain.plant} {chain.label}: {setting} trained or found")
    return {"models": {s: v for s, v in out.items() if s in chain.settings}, "seconds": seconds}
