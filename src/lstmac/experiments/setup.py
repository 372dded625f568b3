"""One controller in one comparison setting: its config, and the metrics of its runs.

What the tuning searches (:mod:`lstmac.experiments.tuning`) and the benchmark
(:mod:`lstmac.experiments.benchmark`) share: :func:`controller_config` builds the validated config
of a controller kind on a plant preset's experiment (:func:`lstmac.config.schema.plant_experiment`),
in a setting (:mod:`lstmac.config.settings`), with tuned values and trained model folders;
:func:`run_metrics` computes the per-run metrics of a batch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from lstmac._errors import ConfigError
from lstmac.config.schema import Config, load_config, plant_experiment
from lstmac.config.settings import SETTINGS
from lstmac.controllers.registry import model_kinds, parse_kind
from lstmac.core.metrics import tracking_error
from lstmac.core.plant import PLANT_PRESETS
from lstmac.core.units import RAD2DEG
from lstmac.store.model import trained_base

__all__ = [
    "experiment_for_plant",
    "controller_config",
    "batch_metrics",
    "run_metrics",
    "METRIC_SIGNALS",
    "check_plant",
    "check_setting",
]

#: the signals :func:`batch_metrics` reads.
METRIC_SIGNALS = ("x", "x_m", "u", "rate_sat")


def check_plant(plant: Any) -> str:
    """A plant preset name, or a ConfigError naming the known ones."""
    if not isinstance(plant, str) or plant not in PLANT_PRESETS:
        raise ConfigError(f"unknown plant preset {plant!r}; known: {', '.join(sorted(PLANT_PRESETS))}")
    return plant


def check_setting(setting: Any) -> str:
    """A comparison setting's name, or a ConfigError naming the three."""
    if not isinstance(setting, str) or setting not in SETTINGS:
        raise ConfigError(f"unknown setting {setting!r}; choose one of {', '.join(SETTINGS)}")
    return setting


def experiment_for_plant(plant: str) -> dict[str, Any]:
    """The experiment defaults of a plant preset (its command, LQR weights, ANN), without its
    schedule and run length, which the study chooses."""
    base = plant_experiment(check_plant(plant), "simulate")
    base = {k: v for k, v in base.items() if k not in ("uncertainty", "simulation")}
    base.setdefault("plant", {})["preset"] = plant
    return base


def controller_config(
    plant: str,
    kind: str,
    setting: str,
    *,
    tuned: Mapping[str, Any] | None = None,
    models: Mapping[str, str] | None = None,
    dt: float = 0.01,
    seed: int = 0,
) -> Config:
    """The validated :class:`~lstmac.config.Config` of one controller in one setting.

    Arguments:
        plant: plant preset name.
        kind: controller kind (``ann``, ``ann+lstm``, ``l1``...) or ``baseline``.
        setting: ``ideal``, ``limits`` or ``real``.
        tuned: ``{kind: {component kind: values}}`` for this plant and setting (the kinds it does
            not name run with their defaults; a compensator trained over another base law than the
            ANN, with the base's values it was trained with).
        models: ``{component kind: model folder}`` (``lstm``, ``gru``).
        dt, seed: the step and the config's seed.

    Raises:
        ConfigError: an unknown plant, kind or setting, a tuned table of the wrong shape, or a
            compensator without its model.
    """
    check_setting(setting)
    comps = parse_kind(kind)
    if tuned is not None and not isinstance(tuned, Mapping):
        raise ConfigError(f"tuned values must be a table {{kind: {{component: values}}}}, got {tuned!r:.80}")
    tables = (tuned or {}).get(kind) or {}
    if not isinstance(tables, Mapping) or not all(isinstance(v, Mapping) for v in tables.values()):
        raise ConfigError(
            f"the tuned values of {kind} must be a table {{component: {{name: value}}}}, got {tables!r:.80}"
        )
    stray = [c for c in tables if c not in comps]
    if stray:
        raise ConfigError(
            f"the tuned values of {kind} name the component(s) {', '.join(stray)}, which are not part "
            f"of {kind} (its components: {', '.join(comps) or 'none'})"
        )
    if models is not None and not isinstance(models, Mapping):
        raise ConfigError(f"models must be a table {{component kind: model folder}}, got {models!r:.80}")
    data = experiment_for_plant(plant)
    ctrl: dict[str, Any] = dict(data.get("controller", {}))
    ctrl["kind"] = kind
    for comp, values in tables.items():
        table = dict(ctrl.get(comp, {}))
        table.update(values)
        ctrl[comp] = table
    for comp in comps:
        if comp in (models or {}):
            table = dict(ctrl.get(comp, {}))
            table["model"] = str(models[comp])
            ctrl[comp] = table
        elif comp in model_kinds():
            raise ConfigError(f"controller {kind} needs a trained {comp} model: give --model {comp}=DIR")
    # a compensator trained over another law than the ANN runs over that law's values it was trained
    # with (its model folder's config.toml), unless the tuned table gives them
    for comp in comps[1:]:
        found = trained_base(models[comp]) if comp in (models or {}) else None
        if found is not None and found[0] == comps[0] and comps[0] not in tables:
            ctrl[comps[0]] = {**dict(ctrl.get(comps[0], {})), **found[1]}
    data["controller"] = ctrl
    data["setting"] = setting
    data["seed"] = seed
    data.setdefault("simulation", {})["dt"] = dt
    return load_config(None, data, base={})


def batch_metrics(
    sig: Mapping[str, np.ndarray],
    diverged: np.ndarray,
    *,
    dt: float,
    C_out: np.ndarray,
    state_names: Sequence[str],
    state_units: Sequence[str],
    input_unit: str,
) -> dict[str, np.ndarray]:
    """Per-run metrics of a batch of records (arrays with a leading run axis).

    The definitions are :func:`lstmac.core.metrics.compute_metrics`' (``peak_rate_u``,
    ``total_variation_u``, ``frac_rate_sat``), vectorised over the runs.
    """
    missing = [name for name in METRIC_SIGNALS if name not in sig]
    if "e" in sig and "x" in missing and "x_m" in missing:  # the error itself stands in for x - x_m
        missing = [name for name in missing if name not in ("x", "x_m")]
    if missing:
        raise ConfigError(
            f"the run metrics need the recorded signals {', '.join(METRIC_SIGNALS)}; missing: "
            f"{', '.join(missing)} (record them: record=({', '.join(repr(n) for n in METRIC_SIGNALS)}))"
        )
    e = tracking_error(sig)  # x - x_m: with sensors, e is the measured error
    u = np.asarray(sig["u"])[..., 0]
    with np.errstate(invalid="ignore", over="ignore"):
        y = e @ C_out[:, 0]
    bad = np.asarray(diverged) >= 0
    bad = bad | ~np.all(np.isfinite(e), axis=(1, 2)) | ~np.all(np.isfinite(u), axis=1)
    out_unit = state_units[int(np.argmax(np.abs(C_out[: len(state_units), 0])))]
    conv = lambda unit: RAD2DEG if unit.startswith("rad") else 1.0  # noqa: E731
    with np.errstate(invalid="ignore", over="ignore"):
        res: dict[str, np.ndarray] = {
            "peak_e_y": np.max(np.abs(y), axis=1) * conv(out_unit),
            "rms_e_y": np.sqrt(np.mean(y * y, axis=1)) * conv(out_unit),
        }
        for i, (name, unit) in enumerate(zip(state_names, state_units)):
            res[f"peak_e_{name}"] = np.max(np.abs(e[..., i]), axis=1) * conv(unit)
            res[f"rms_e_{name}"] = np.sqrt(np.mean(e[..., i] ** 2, axis=1)) * conv(unit)
        du = np.diff(u, axis=1)
        res["peak_dudt"] = np.max(np.abs(du), axis=1) / dt * conv(input_unit)
        res["tv_u"] = np.sum(np.abs(du), axis=1) * conv(input_unit)
        res["rate_sat"] = np.mean(np.asarray(sig["rate_sat"])[..., 0] != 0, axis=1)
    for key in res:
        res[key] = np.where(bad | ~np.isfinite(res[key]), np.inf, res[key])
    res["diverged"] = bad.astype(float)
    return res


def run_metrics(sig: Mapping[str, np.ndarray], diverged: Any, *, design: Any, dt: float) -> dict[str, np.ndarray]:
    """:func:`batch_metrics` of a design's plant (its output map, names and units); a single run's
    records (no run axis) are given one."""
    pl = design.plant
    if "u" in sig and np.ndim(sig["u"]) == 2:
        sig = {k: np.asarray(v)[None] for k, v in sig.items()}
    C_out = np.zeros((design.A.shape[0], pl.s))
    C_out[: pl.n_p] = pl.C_p
    return batch_metrics(
        sig,
        np.asarray(diverged).reshape(-1),
        dt=dt,
        C_out=C_out,
        state_names=pl.state_names,
        state_units=pl.state_units,
        input_unit=pl.input_units[0],
    )
