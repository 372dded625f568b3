"""Model folders (a trained compensator) and training checkpoints.

A model folder holds

* ``weights.eqx``: the network (equinox serialisation);
* ``model.json``: the network's kind and hyper-parameters (``network``), the normalisation
  constants, sampling period, variant flags, the network's ``precision`` in the loop
  (``"float64"`` or ``"float32"``; absent in older folders, which load as float64; the weights
  themselves are always stored in float64), the plant and design it was trained for, dt,
  seed, package version, git revision, training summary and the SHA-256 of ``weights.eqx``;
* ``config.toml``: the resolved training configuration.

Loading checks all of it and raises :class:`~lstmac.CheckpointError` on a missing,
corrupt, truncated or mismatched file.  Files are written atomically and
``model.json`` last, so a crash never leaves a folder that loads.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import equinox as eqx
import numpy as np

from lstmac._errors import CheckpointError, ConfigError
from lstmac._faults import fault_point
from lstmac._jax import jax
from lstmac.controllers.compensator import Compensator, cast_floating, check_precision
from lstmac.controllers.networks import NETWORKS
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.store.io import atomic_write, run_metadata, to_jsonable, write_json, write_toml

__all__ = [
    "save_model",
    "load_model",
    "LoadedModel",
    "save_checkpoint",
    "load_checkpoint",
    "read_checkpoint_meta",
    "checkpoint_seconds",
    "MODEL_FORMAT",
    "resolve_model_dir",
    "trained_base",
]

MODEL_FORMAT = 2
READABLE_FORMATS = (2,)
CHECKPOINT_FORMAT = 1


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _serialise(tree: Any) -> bytes:
    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, tree)
    return buf.getvalue()


def _deserialise(path: Path, template: Any, what: str) -> Any:
    try:
        with open(path, "rb") as fh:
            return eqx.tree_deserialise_leaves(fh, template)
    except Exception as exc:  # equinox/numpy raise various errors on bad bytes or shapes
        raise CheckpointError(
            f"{what} {path} does not match the expected network ({type(exc).__name__}: {exc})"
        ) from None


def _design_fingerprint(design: ClosedLoopDesign) -> dict[str, Any]:
    p = design.plant
    return {
        "plant": p.name,
        "A_p": p.A_p.tolist(),
        "B_p": p.B_p.tolist(),
        "C_p": p.C_p.tolist(),
        "K": design.K.tolist(),
    }


def save_model(
    path: str | Path,
    comp: Compensator,
    *,
    design: ClosedLoopDesign,
    dt: float,
    seed: int,
    normalisation: dict[str, Any],
    config: dict[str, Any] | None = None,
    training: dict[str, Any] | None = None,
) -> Path:
    """Write a model folder (atomically, ``model.json`` last)."""
    out = Path(path)
    out.mkdir(parents=True, exist_ok=True)
    net = comp.net
    if any(eqx.is_inexact_array(leaf) and leaf.dtype != np.float64 for leaf in jax.tree.leaves(net)):
        net = cast_floating(net, np.float64)  # the folder holds float64 weights in every precision
    data = _serialise(net)
    atomic_write(out / "weights.eqx", lambda fh: fh.write(data), mode="wb")
    if config is not None:
        write_toml(out / "config.toml", config)
    meta = run_metadata(seed)
    if config is not None:
        meta["config_sha256"] = _sha256(out / "config.toml")
    meta.update(
        {
            "format": MODEL_FORMAT,
            "kind": "compensator",
            "network": {"kind": comp.net.kind, **comp.net.hyperparameters()},
            "input_size": comp.net.input_size,
            "hidden_size": comp.net.hidden_size,
            "output_size": comp.net.output_size,
            "period_steps": comp.period,
            "dt": dt,
            "rate_input": comp.rate_input,
            "inputs": list(comp.input_names),
            **({"position": comp.position} if "residual" in comp.input_names else {}),
            "zero_offset": comp.zero_offset,
            "offset_samples": comp.offset_samples,
            "precision": comp.precision,
            "e_min": np.asarray(comp.e_min).tolist(),
            "e_max": (np.asarray(comp.e_min) + np.asarray(comp.e_range)).tolist(),
            "normalisation": normalisation,
            "design": _design_fingerprint(design),
            "output_bound": comp.net.output_bound(),
            "training": training or {},
            "weights_sha256": hashlib.sha256(data).hexdigest(),
        }
    )
    write_json(out / "model.json", meta)
    return out


@dataclass
class LoadedModel:
    """A model folder read back: the compensator (k_lstm = 1) and its metadata."""

    component: Compensator
    meta: dict[str, Any]
    path: Path


def resolve_model_dir(path: str | Path) -> Path:
    """Accept a model folder or a training output folder that contains ``model/``."""
    p = Path(path)
    if (p / "model.json").exists() or not (p / "model" / "model.json").exists():
        return p
    return p / "model"


def trained_base(path: str | Path) -> tuple[str, dict[str, Any]] | None:
    """The base law a compensator was trained over and that law's values, from the model folder's
    config.toml (``[train] base`` and ``[controller.<base>]``); None for a model trained over the
    ANN (the paper's, whose gains come from the setting) or a folder without them.

    Arguments:
        path: a model folder or a training output folder holding ``model/``.

    Returns:
        ``(base kind, {name: value})`` or None.
    """
    import tomllib

    folder = resolve_model_dir(path)
    try:
        trained = tomllib.loads((folder / "config.toml").read_text())
    except (OSError, tomllib.TOMLDecodeError):
        return None
    base = trained.get("train", {}).get("base")
    values = trained.get("controller", {}).get(base) if isinstance(base, str) else None
    if base in (None, "ann") or not isinstance(values, dict) or not values:
        return None
    return str(base), dict(values)


def load_model(path: str | Path, *, design: ClosedLoopDesign | None = None, dt: float | None = None) -> LoadedModel:
    """Read and check a model folder.

    Arguments:
        path: the model folder (or a training output folder containing ``model/``).
        design: when given, the model must have been trained for the same plant and baseline.
        dt: when given, the model's step size must match.

    Raises:
        CheckpointError: missing files, bad JSON, checksum mismatch (corrupt or
            truncated weights), wrong shapes, or a design/dt mismatch.
    """
    folder = resolve_model_dir(path)
    meta_path = folder / "model.json"
    if not folder.is_dir():
        raise CheckpointError(f"model folder {folder} does not exist")
    if not meta_path.exists():
        raise CheckpointError(f"{folder} is not a model folder: model.json is missing")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{meta_path} is corrupt: {exc}") from None
    if not isinstance(meta, dict) or meta.get("kind") != "compensator":
        raise CheckpointError(f"{meta_path} does not describe an lstmac compensator model")
    if meta.get("format") not in READABLE_FORMATS:
        raise CheckpointError(
            f"{meta_path} has format {meta.get('format')!r}; this lstmac reads formats "
            f"{list(READABLE_FORMATS)} (another lstmac wrote it: save it again with this one)"
        )
    network = meta.get("network")
    if not isinstance(network, dict) or network.get("kind") not in NETWORKS:
        raise CheckpointError(f"{meta_path} names an unknown network {network!r}; known: {sorted(NETWORKS)}")
    required = (
        "input_size",
        "hidden_size",
        "output_size",
        "period_steps",
        "dt",
        "rate_input",
        "zero_offset",
        "offset_samples",
        "e_min",
        "e_max",
        "design",
        "weights_sha256",
    )
    missing = [k for k in required if k not in meta]
    if missing:
        raise CheckpointError(f"{meta_path} lacks the keys {missing}")
    weights = folder / "weights.eqx"
    if not weights.exists():
        raise CheckpointError(f"{folder}: weights.eqx is missing")
    if _sha256(weights) != meta["weights_sha256"]:
        raise CheckpointError(f"{weights} is corrupt or truncated: its SHA-256 does not match model.json")
    if "config_sha256" in meta:  # the configuration that produced the weights is part of the model
        cfg_path = folder / "config.toml"
        if not cfg_path.exists():
            raise CheckpointError(
                f"{folder}: config.toml is missing (the model records the configuration it was trained with)"
            )
        if _sha256(cfg_path) != meta["config_sha256"]:
            raise CheckpointError(
                f"{cfg_path} was edited after training (its SHA-256 does not match model.json); restore it, or retrain"
            )
    cls = NETWORKS[network["kind"]]
    try:  # the network's shapes only (jax.ShapeDtypeStruct leaves): nothing is initialised, or compiled
        template = eqx.filter_eval_shape(
            lambda: cls.create(
                int(meta["input_size"]), int(meta["hidden_size"]), int(meta["output_size"]), key=jax.random.PRNGKey(0)
            )
        )
    except (ConfigError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{meta_path} has invalid sizes: {exc}") from None
    net = _deserialise(weights, template, "weights")
    if not all(np.all(np.isfinite(np.asarray(leaf))) for leaf in jax.tree.leaves(net)):
        raise CheckpointError(f"{weights} contains non-finite weights")
    inputs = meta.get("inputs")
    plain = inputs is None or tuple(inputs) in (("error",), ("error", "flag"))
    if not plain and (design is None or dt is None):
        raise CheckpointError(
            f"the model in {folder} reads the inputs {inputs}: load it with its design and step "
            "(load_model(path, design=..., dt=...))"
        )
    try:
        precision = check_precision(meta.get("precision", "float64"))
        comp = Compensator(
            net,
            meta["e_min"],
            meta["e_max"],
            k_lstm=1.0,
            period=int(meta["period_steps"]),
            rate_input=bool(meta["rate_input"]),
            inputs=None if inputs is None else tuple(inputs),
            design=None if plain else design,
            dt=None if plain else float(meta["dt"]),
            position=str(meta.get("position", "measured")),
            zero_offset=bool(meta["zero_offset"]),
            offset_samples=int(meta["offset_samples"]),
            precision=precision,
        )
    except ConfigError as exc:
        raise CheckpointError(f"{meta_path}: {exc}") from None
    if design is not None:
        fp = _design_fingerprint(design)
        mine = meta["design"]
        if not isinstance(mine, dict):
            raise CheckpointError(f"{meta_path}: its design entry is not a table")
        for key in ("A_p", "B_p", "C_p", "K"):
            try:  # a hand-edited matrix may be ragged or hold text: it differs, and is named
                same = key in mine and np.shape(fp[key]) == np.shape(np.asarray(mine[key], dtype=float))
                same = same and np.allclose(np.asarray(mine[key], dtype=float), fp[key], rtol=1e-9, atol=1e-12)
            except (TypeError, ValueError):
                same = False
            if not same:
                raise CheckpointError(
                    f"the model in {folder} was trained for another plant or baseline ({key} differs: "
                    f"model plant {mine.get('plant')!r}, this plant {fp['plant']!r})"
                )
        try:
            comp.check(design)
        except ConfigError as exc:
            raise CheckpointError(f"the model in {folder} does not fit this plant: {exc}") from None
    if dt is not None and abs(float(meta["dt"]) - float(dt)) > 1e-12:
        raise CheckpointError(f"the model was trained with dt = {meta['dt']} s, the simulation uses dt = {dt} s")
    return LoadedModel(comp, meta, folder)


# --------------------------------------------------------------- checkpoints
def save_checkpoint(folder: str | Path, state: Any, *, fingerprint: dict[str, Any]) -> Path:
    """Write a training checkpoint atomically: the arrays first, then ``state.json`` (the commit)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # left by a process killed while writing: the arrays' .state-*.tmp and state.json's .state.json.*.tmp
    for stale in folder.glob(".state*.tmp"):
        stale.unlink(missing_ok=True)
    arrays = {
        "params": state.params,
        "opt_state": state.opt_state,
        "best_params": state.best_params,
        "average": state.average,
    }
    data = _serialise(jax.tree.map(np.asarray, arrays))
    name = f"state-{state.episode:06d}.eqx"

    def write(fh: Any) -> None:
        half = len(data) // 2
        fh.write(data[:half])
        fh.flush()
        fault_point("checkpoint-write")
        fh.write(data[half:])

    atomic_write(folder / name, write, mode="wb")
    fault_point("checkpoint-commit")
    meta = {
        "format": CHECKPOINT_FORMAT,
        "episode": state.episode,
        "arrays": name,
        "arrays_sha256": hashlib.sha256(data).hexdigest(),
        "best_score": [float(x) if np.isfinite(x) else None for x in state.best_score],
        "best_episode": [int(x) for x in state.best_episode],
        "fingerprint": fingerprint,
        "log": state.log,
        "seconds": float(getattr(state, "seconds", 0.0)),
    }
    write_json(folder / "state.json", meta)
    for old in folder.glob("state-*.eqx"):
        if old.name != name:
            old.unlink(missing_ok=True)
    return folder / "state.json"


def read_checkpoint_meta(folder: str | Path, *, fingerprint: dict[str, Any]) -> dict[str, Any]:
    """A checkpoint's ``state.json`` (episode, log, best scores), checked to belong to this run."""
    folder = Path(folder)
    path = folder / "state.json"
    if not path.exists():
        raise CheckpointError(f"no checkpoint to resume in {folder} (state.json is missing)")
    try:
        meta = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"checkpoint {path} is corrupt: {exc}") from None
    if not isinstance(meta, dict) or meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {path} has an unknown format {meta.get('format') if isinstance(meta, dict) else None!r}"
        )
    theirs = to_jsonable(meta.get("fingerprint"))
    mine = to_jsonable(fingerprint)
    if theirs != mine:
        diff = sorted(
            k
            for k in set(theirs if isinstance(theirs, dict) else {}) | set(mine)
            if (theirs if isinstance(theirs, dict) else {}).get(k) != mine.get(k)
        )
        raise CheckpointError(
            f"checkpoint {path} was written by a different training set-up (differs in: {diff}); "
            "resume with the same configuration, or start a new --out folder"
        )
    return meta


def load_checkpoint(folder: str | Path, template: Any, *, fingerprint: dict[str, Any]) -> Any:
    """Read a checkpoint into a copy of ``template`` (a fresh TrainState); check it matches the run."""
    folder = Path(folder)
    meta = read_checkpoint_meta(folder, fingerprint=fingerprint)
    arrays_path = folder / str(meta.get("arrays"))
    if not arrays_path.exists():
        raise CheckpointError(f"checkpoint arrays {arrays_path} are missing")
    if _sha256(arrays_path) != meta.get("arrays_sha256"):
        raise CheckpointError(f"checkpoint arrays {arrays_path} are corrupt or truncated (SHA-256 mismatch)")
    tmpl = jax.tree.map(
        np.asarray,
        {
            "params": template.params,
            "opt_state": template.opt_state,
            "best_params": template.best_params,
            "average": template.average,
        },
    )
    arrays = _deserialise(arrays_path, tmpl, "checkpoint arrays")
    template.params = list(arrays["params"])
    template.opt_state = list(arrays["opt_state"])
    template.best_params = list(arrays["best_params"])
    template.average = list(arrays["average"])
    template.episode = int(meta["episode"])
    template.best_score = np.array([np.inf if x is None else x for x in meta["best_score"]], dtype=float)
    template.best_episode = np.array(meta["best_episode"], dtype=int)
    template.log = list(meta.get("log", []))
    template.seconds = checkpoint_seconds(meta)
    template.seconds_measured = isinstance(meta.get("seconds"), (int, float))
    return template


def checkpoint_seconds(meta: dict[str, Any]) -> float:
    """The wall-clock seconds a checkpoint's training took up to it.

    A checkpoint written before it carried its time gives the sum of its first seed's episode times
    instead: a lower bound, which leaves out the normalisation, the validations and the compiling.
    """
    if isinstance(meta.get("seconds"), (int, float)):
        return float(meta["seconds"])
    log = [row for row in meta.get("log", []) if isinstance(row, dict)]
    first = log[0].get("seed") if log else None
    return float(sum(float(row.get("seconds") or 0.0) for row in log if row.get("seed") == first))
