"""Assembly: the objects a validated config describes (plant, design, components, actuator,
sensors, command, uncertainty and simulator).

Only this module turns config models into objects; the objects know nothing of TOML.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from lstmac._errors import ConfigError, LstmacError
from lstmac.config.schema import (
    PLANT_EXPERIMENTS,
    REGISTERED_EXPERIMENTS,
    ActuatorConfig,
    Config,
    PlantConfig,
    ReferenceConfig,
    SensorsConfig,
    UncertaintyConfig,
    config_to_dict,
    read_config_file,
    resolve_config,
)
from lstmac.config.settings import default_sampling, setting_models
from lstmac.controllers import AdaptiveNN, ANNConfig, BuildContext, Component, Planner
from lstmac.controllers.registry import build_component
from lstmac.core.actuator import Actuator, IdealActuator, SaturatingActuator
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.plant import PLANT_PRESETS, ActuatorLimits, LinearPlant, get_plant, matching_gain
from lstmac.core.reference import CustomReference, Doublet, Reference, SquareWave, Step
from lstmac.core.sensors import Sensors
from lstmac.core.simulator import Simulator
from lstmac.core.solvers import SOLVERS
from lstmac.core.uncertainty import Uncertainty, get_uncertainty
from lstmac.store.model import load_model

if TYPE_CHECKING:
    from lstmac.core.result import SimulationResult

__all__ = [
    "Experiment",
    "build",
    "build_plant",
    "build_uncertainty",
    "build_reference",
    "build_actuator",
    "build_sensors",
    "build_ann",
    "default_duration",
    "register_plant",
]


@dataclass
class Experiment:
    """The objects a config describes."""

    config: Config
    plant: LinearPlant
    design: ClosedLoopDesign
    components: tuple[Component | Planner, ...]
    actuator: Actuator
    reference: Reference
    uncertainty: Uncertainty
    simulator: Simulator
    duration: float
    K_u: np.ndarray | None = None

    def run(self) -> SimulationResult:
        """The experiment's run: its uncertainty over its duration, at its seed."""
        return self.simulator.run(
            self.uncertainty, duration=self.duration, seed=self.config.seed, config=config_to_dict(self.config)
        )


def build_plant(cfg: PlantConfig) -> LinearPlant:
    if cfg.preset is not None:
        plant = get_plant(cfg.preset)
        kw: dict[str, Any] = {}
    else:
        plant = None
        kw = {"A_p": np.asarray(cfg.A_p), "B_p": np.asarray(cfg.B_p), "C_p": np.asarray(cfg.C_p), "name": "custom"}
    for key in ("state_names", "state_units", "input_names", "input_units", "output_names"):
        val = getattr(cfg, key)
        if val is not None:
            kw[key] = tuple(val)
    if cfg.limits is not None:
        lim = cfg.limits
        kw["limits"] = ActuatorLimits(np.atleast_1d(lim.u_min), np.atleast_1d(lim.u_max), np.atleast_1d(lim.rate_max))
    if plant is None:
        return LinearPlant(**kw)
    if not kw:
        return plant
    return replace(plant, **kw)


def build_uncertainty(cfg: UncertaintyConfig, plant: LinearPlant) -> Uncertainty:
    if cfg.segments is not None:
        pieces = [(s.start, s.end, s.expr) for s in cfg.segments]
        return Uncertainty.from_expressions(
            pieces, plant.state_names, m=plant.m, scale=cfg.scale, name=cfg.name or "custom"
        )
    return get_uncertainty(str(cfg.preset), plant.state_names, scale=cfg.scale, m=plant.m)


def build_reference(cfg: ReferenceConfig, s: int) -> Reference:
    amp = 0.1 if cfg.amplitude is None else cfg.amplitude
    if cfg.kind == "step":
        return Step(amp, cfg.t_start, s=s)
    if cfg.kind == "square":
        return SquareWave(amp, cfg.period, cfg.t_start, s=s)
    if cfg.kind == "doublet":
        return Doublet(amp, cfg.t_start, cfg.width, s=s)
    return CustomReference(cfg.expr, s=s, amplitude=cfg.amplitude if cfg.amplitude is not None else None)


def build_actuator(cfg: ActuatorConfig, plant: LinearPlant) -> Actuator:
    if not cfg.saturation:
        return IdealActuator(lag=cfg.lag)
    lim = plant.limits
    u_min = cfg.u_min if cfg.u_min is not None else (None if lim is None else lim.u_min)
    u_max = cfg.u_max if cfg.u_max is not None else (None if lim is None else lim.u_max)
    rate = cfg.rate_max if cfg.rate_max is not None else (None if lim is None else lim.rate_max)
    if u_min is None and u_max is None and rate is None:
        raise ConfigError("saturation is on but the plant has no actuator limits; set actuator.u_min/u_max/rate_max")
    return SaturatingActuator(u_min, u_max, rate, m=plant.m, lag=cfg.lag)


def build_sensors(cfg: SensorsConfig, plant: LinearPlant, dt: float) -> Sensors | None:
    if cfg.is_default():
        return None
    sensors = Sensors(
        cfg.noise_std, bandwidth_hz=cfg.bandwidth_hz, delay=cfg.delay, delay_on=cfg.delay_on, n_p=plant.n_p
    )
    sensors.delay_steps(dt)
    return sensors


def build_ann(cfg: ANNConfig, design: ClosedLoopDesign, *, record_weights: bool = False) -> AdaptiveNN:
    """The ANN of a config (the one factory; the studies and training use it too)."""
    return AdaptiveNN.from_config(cfg, BuildContext(design, 0.01), record_weights=record_weights)


def default_duration(unc: Uncertainty) -> float:
    end = unc.segments[-1].end
    return float(end) if math.isfinite(end) else 60.0


def build(config: Config) -> Experiment:
    """Build plant, design, controllers, actuator, command, uncertainty and simulator from a config.

    Each component of ``controller.kind`` is built by its registered factory from its
    settings (:func:`lstmac.controllers.registry.build_component`); a compensator's model
    folder is loaded and checked against the design and dt.
    """
    try:
        plant = build_plant(config.plant)
        b = config.baseline
        design = ClosedLoopDesign.from_plant(
            plant,
            Q_lqr=np.asarray(b.Q_lqr),
            R_lqr=np.asarray(b.R_lqr),
            Q=np.asarray(b.Q_lyap),
            K=None if b.K is None else np.asarray(b.K),
        )
        dt = config.simulation.dt
        ctx = BuildContext(
            design, dt, plant.limits, load_model=lambda path: load_model(path, design=design, dt=dt).component
        )
        comps: tuple[Component | Planner, ...] = tuple(
            build_component(kind, config.controller.component_config(kind), ctx)
            for kind in config.controller.components()
        )
        if config.setting is not None:
            act = config.actuator
            given = [
                name
                for name, on in (
                    ("saturation (--saturation)", act.saturation),
                    ("lag", act.lag),
                    ("u_min", act.u_min is not None),
                    ("u_max", act.u_max is not None),
                    ("rate_max", act.rate_max is not None),
                )
                if on
            ]
            if given or not config.sensors.is_default():
                what = ", ".join(
                    [f"[actuator] {g}" for g in given] + ([] if config.sensors.is_default() else ["[sensors]"])
                )
                raise ConfigError(
                    f"setting = {config.setting!r} sets the actuator and sensors itself: give either "
                    f"it or {what}, not both"
                )
            actuator, sensors = setting_models(plant, config.setting, dt=dt)
        else:
            actuator = build_actuator(config.actuator, plant)
            sensors = build_sensors(config.sensors, plant, dt)
        reference = build_reference(config.reference, plant.s)
        unc = build_uncertainty(config.uncertainty, plant)
        K_u = None
        if config.plant.A_true is not None:
            K_u = matching_gain(plant, np.asarray(config.plant.A_true))
            unc = unc.plus_linear(K_u)
        sim = Simulator(
            design,
            comps,
            actuator=actuator,
            reference=reference,
            dt=config.simulation.dt,
            solver=SOLVERS[config.simulation.solver](),
            sensors=sensors,
            sampling=config.simulation.sampling or default_sampling(config.setting),
        )
        duration = config.simulation.duration or default_duration(unc)
    except LstmacError:
        raise
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"invalid configuration: {exc}") from None
    return Experiment(config, plant, design, comps, actuator, reference, unc, sim, float(duration), K_u)


def register_plant(name: str, config: str | os.PathLike | dict[str, Any], *, replace: bool = False) -> LinearPlant:
    """Make a plant given by its matrices a plant preset, with its experiment, for this process: the
    studies that take a preset name (``lstmac.experiments.benchmark.run_benchmark``, the tuning, the
    sweeps' evaluations) then run on it, the peers with their defaults.

    Arguments:
        name: the preset's name (not ``b747`` or ``wing-rock``).
        config: a config file (TOML) or table whose ``[plant]`` gives the matrices (``A_p``, ``B_p``,
            ``C_p``, names, units, ``limits``); its other tables (``uncertainty``, ``reference``,
            ``baseline``, ``controller``, ``train``...) are the experiment every command starts from.
        replace: allow a name that was registered before.

    Returns:
        The :class:`~lstmac.core.plant.LinearPlant`.

    Raises:
        ConfigError: a taken name, or a config that does not validate or gives no matrices.

    Example:
        >>> plant = register_plant("mass-spring", {"plant": {"A_p": [[0.0, 1.0], [-2.0, -0.5]],
        ...     "B_p": [[0.0], [1.0]], "C_p": [[1.0], [0.0]]}})
        >>> plant.n_p
        2
    """

    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"a plant preset name must be a non-empty string, got {name!r}")
    if name in PLANT_EXPERIMENTS or (name in PLANT_PRESETS and not (replace and name in REGISTERED_EXPERIMENTS)):
        raise ConfigError(
            f"the plant preset {name!r} exists" + (" (pass replace=True)" if name in REGISTERED_EXPERIMENTS else "")
        )
    data = read_config_file(config) if isinstance(config, (str, os.PathLike)) else copy.deepcopy(dict(config))
    table = data.get("plant")
    if not isinstance(table, dict) or "A_p" not in table or table.get("preset") is not None:
        raise ConfigError(f"register_plant({name!r}): the config's [plant] must give the matrices A_p, B_p, C_p")
    cfg = resolve_config(data, source=f"the config of plant {name!r}")
    plant = build_plant(cfg.plant)
    plant = dataclasses.replace(plant, name=name)
    PLANT_PRESETS[name] = lambda plant=plant: plant
    REGISTERED_EXPERIMENTS[name] = {k: v for k, v in data.items() if k != "plant"}
    return plant
