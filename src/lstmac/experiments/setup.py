"""One controller in one comparison setting: its config, and the metrics of its runs.

What the tuning searches (:mod:`lstmac.experiments.tuning`) and the benchmark
(:mod:`lstmac.experiments.benchmark`) share: :func:`controller_config` builds the validated config
of a controller kind on a plant preset's experiment (:func:`lstmac.config.schema.plant_experiment`),
in a setting (:mod:`lstmac.config.settings`), with tuned values and trained model folders;
:func:`run_metrics` computes the per-run metrics of a batch.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from lstmac._errors import ConfigError
from lstmac.config.schema import Config, load_config, plant_experiment
from lstmac.config.settings import SETTINGS
from lstmac.controllers.registry import model_kinds, parse_kind
from lstmac.core.metrics import METRIC_SIGNALS, batch_metrics, run_metrics, tracking_error  # noqa: F401
from lstmac.core.plant import PLANT_PRESETS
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
