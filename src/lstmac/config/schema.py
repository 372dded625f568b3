"""The configuration schema: pydantic models, TOML loading, merging and writing.

A config file can set everything the command-line flags set, and more; flags
override the file.  Unknown keys are errors (so typos do not pass silently), and no value
is coerced into a type it does not have (:class:`lstmac._strict.StrictModel`).
All values are SI (radians).  Defaults are the paper's values where the paper gives them
(as docs/method.md fixes them), and lstmac's documented choices elsewhere; each field's description
says which.  The defaults live only in the pydantic models (here, beside each controller
in lstmac.controllers, and lstmac.config.training.TrainConfig); the preset TOML files hold only
what differs from them.

This module only describes and validates; :mod:`lstmac.config.assembly` builds the objects a
config describes.
"""

from __future__ import annotations

import copy
import json
import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from lstmac._errors import ConfigError
from lstmac._strict import StrictModel, error_message
from lstmac.config.training import TrainConfig
from lstmac.controllers import ANNConfig
from lstmac.controllers.registry import config_for, parse_kind
from lstmac.controllers.registry import kinds as registered_kinds
from lstmac.core.budget import MAX_SEED
from lstmac.store.io import strip_none, write_toml

__all__ = [
    "Config",
    "load_config",
    "dump_config",
    "experiment_defaults",
    "resolve_config",
    "config_to_dict",
    "read_config_file",
    "deep_merge",
    "MAX_SEED",
    "PLANT_EXPERIMENTS",
    "TRAIN_COMMANDS",
    "plant_experiment",
    "chosen_plant",
    "REGISTERED_EXPERIMENTS",
]

Matrix = list[list[float]]
Vector = list[float]
Gain = float | Vector | Matrix


_Model = StrictModel


class LimitsConfig(_Model):
    u_min: float | Vector = Field(description="lower magnitude limit per input (SI)")
    u_max: float | Vector = Field(description="upper magnitude limit per input (SI)")
    rate_max: float | Vector = Field(description="rate limit per input (SI units per second)")


class PlantConfig(_Model):
    preset: str | None = Field(
        "b747",
        description="plant preset: b747 (default, docs/method.md section 2) or wing-rock "
        "(docs/wing_rock.md); set to null to give matrices",
    )
    A_p: Matrix | None = Field(None, description="state matrix (n_p x n_p)")
    B_p: Matrix | None = Field(None, description="input matrix (n_p x m)")
    C_p: Matrix | None = Field(None, description="output matrix, paper convention y = C_p^T x_p (n_p x s)")
    state_names: list[str] | None = None
    state_units: list[str] | None = None
    input_names: list[str] | None = None
    input_units: list[str] | None = None
    output_names: list[str] | None = None
    limits: LimitsConfig | None = Field(None, description="actuator limits (default: the preset's)")
    A_true: Matrix | None = Field(
        None, description="Remark 1: the true, unknown state matrix A_u; K_u with A_p = A_u - B_p K_u is folded into f"
    )

    @model_validator(mode="before")
    @classmethod
    def _matrices_replace_preset(cls, data: Any) -> Any:
        if isinstance(data, dict) and "A_p" in data and "preset" not in data:
            data = {**data, "preset": None}
        return data

    @model_validator(mode="after")
    def _one_source(self) -> PlantConfig:
        given = [self.A_p is not None, self.B_p is not None, self.C_p is not None]
        if self.preset is None and not all(given):
            raise ValueError("give either a preset or all of A_p, B_p and C_p")
        if self.preset is not None and any(given):
            raise ValueError("give either a preset or the matrices A_p, B_p, C_p, not both")
        return self


class BaselineConfig(_Model):
    Q_lqr: Gain = Field(1.0, description="LQR state weight (scalar times I, diagonal, or matrix); default I (paper)")
    R_lqr: Gain = Field(1.0, description="LQR input weight; default 1 (paper)")
    Q_lyap: Gain = Field(1.0, description="Lyapunov weight Q in A_m^T P + P A_m = -Q; default I (paper)")
    K: Matrix | None = Field(None, description="baseline gain to use instead of LQR (m x n)")


class ControllerConfig(_Model):
    """The loop's components and their configs.

    ``kind`` lists the components joined by ``+`` (``ann``, ``ann+lstm``, ``oracle``...) or
    is ``baseline`` (the LQR alone).  Each kind's values are the table
    ``[controller.<kind>]``, validated by that kind's pydantic config model
    (:func:`lstmac.controllers.registry.config_for`).  ``[controller.ann]`` is always
    there: it is the ANN that the LSTM trains with.
    """

    model_config = ConfigDict(extra="allow", validate_assignment=True, allow_inf_nan=False)

    kind: str = Field(
        "ann",
        description="components joined by '+' (registered kinds: see `lstmac simulate --help`), "
        "or baseline; default ann (the paper's ANN only)",
    )
    ann: ANNConfig = Field(default_factory=lambda: config_for("ann"))
    model: str | None = Field(
        None, description="trained model folder of the compensator (for ann+lstm); the same as [controller.lstm] model"
    )

    @model_validator(mode="after")
    def _kinds(self) -> ControllerConfig:
        try:
            parse_kind(self.kind)
            for key, val in (self.model_extra or {}).items():
                if key not in registered_kinds():
                    raise ConfigError(
                        f"unknown table [controller.{key}]; registered controller kinds: "
                        f"{', '.join(registered_kinds())}"
                    )
                if not isinstance(val, dict):
                    raise ConfigError(f"[controller.{key}] must be a table of values, got {val!r}")
                config_for(key, val)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None
        return self

    def components(self) -> tuple[str, ...]:
        """The component kinds of the loop, in order."""
        return parse_kind(self.kind)

    def component_config(self, kind: str) -> Any:
        """The validated config of one component kind (its defaults where the config is silent)."""
        if kind == "ann":
            return self.ann
        values = dict((self.model_extra or {}).get(kind) or {})
        if self.model is not None and "model" in type(config_for(kind)).model_fields and "model" not in values:
            values["model"] = self.model
        return config_for(kind, values)


class SegmentConfig(_Model):
    start: float
    end: float
    expr: str | list[str] = Field(description="expression of the state names, x1..x_np and t (one per input)")


class UncertaintyConfig(_Model):
    preset: str | None = Field(
        "paper-test",
        description="paper-train, paper-test (default), wing-rock-train, "
        "wing-rock-test (for the wing-rock plant) or none",
    )
    segments: list[SegmentConfig] | None = Field(None, description="a user-defined schedule instead of a preset")
    scale: float = Field(1.0, description="scaling factor of f (default 1)")
    name: str | None = None

    @field_validator("scale")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError("scale must be finite")
        return v

    @model_validator(mode="before")
    @classmethod
    def _segments_replace_preset(cls, data: Any) -> Any:
        if isinstance(data, dict) and "segments" in data and "preset" not in data:
            data = {**data, "preset": None}
        return data

    @model_validator(mode="after")
    def _one_source(self) -> UncertaintyConfig:
        if self.segments is not None and self.preset is not None:
            raise ValueError("give either a preset or segments, not both")
        if self.segments is None and self.preset is None:
            raise ValueError("give a preset or segments")
        return self


class ReferenceConfig(_Model):
    kind: Literal["step", "square", "doublet", "custom"] = Field("step", description="command shape (default step)")
    amplitude: float | Vector | None = Field(0.1, description="amplitude per output (default 0.1 rad/s)")
    t_start: float = Field(1.0, description="start time (default 1 s)")
    period: float = Field(20.0, gt=0, description="square-wave period")
    width: float = Field(2.0, gt=0, description="doublet half-width")
    expr: str | list[str] | None = Field(None, description="custom command: expression(s) of t")

    @model_validator(mode="after")
    def _custom(self) -> ReferenceConfig:
        if self.kind == "custom" and self.expr is None:
            raise ValueError("a custom reference needs expr")
        return self


class ActuatorConfig(_Model):
    saturation: bool = Field(False, description="apply the actuator limits (off by default; Section IV-C)")
    u_min: float | Vector | None = Field(None, description="override the lower magnitude limit (SI)")
    u_max: float | Vector | None = Field(None, description="override the upper magnitude limit (SI)")
    rate_max: float | Vector | None = Field(None, description="override the rate limit (SI per second)")
    lag: float = Field(
        0.0, ge=0, description="time constant (s) of a first-order actuator lag after the limiter (default 0: none)"
    )


class SensorsConfig(_Model):
    """Measurement noise and transport delay (lstmac.core.sensors); the defaults are perfect sensors."""

    noise_std: float | Vector | None = Field(
        None, description="noise standard deviation per plant state (SI); default none"
    )
    bandwidth_hz: float = Field(10.0, gt=0, description="noise bandwidth f_c (Hz, default 10)")
    delay: float = Field(0.0, ge=0, description="transport delay (s, a whole number of steps; default 0)")
    delay_on: Literal["measurement", "command"] = Field("command", description="where the delay acts (default command)")

    def is_default(self) -> bool:
        return self == SensorsConfig()


class SimulationConfig(_Model):
    dt: float = Field(0.01, gt=0, description="fixed step (default 0.01 s)")
    duration: float | None = Field(
        None, gt=0, description="seconds (default: the end of the uncertainty schedule, 60 s for none)"
    )
    solver: Literal["rk4", "euler"] = Field("rk4", description="the integrator: rk4 (default) or euler")
    sampling: Literal["stage", "step"] | None = Field(
        None,
        description="when the controllers compute their command: stage (at every solver stage, a continuous-time "
        "idealisation) or step (once per step from the sample at t_k, held: a digital computer); "
        "default: step in the real setting, stage otherwise",
    )


class MetricsConfig(_Model):
    windows: list[tuple[float, float]] | None = Field(
        None, description="time windows (default 0-60 s and the whole run)"
    )

    @field_validator("windows")
    @classmethod
    def _ordered(cls, v: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        for lo, hi in v or ():
            if not lo < hi:
                raise ValueError(f"a metrics window must run forwards (t0 < t1), got [{lo}, {hi}]")
        return v

    band: float = Field(0.02, gt=0, description="settling band, fraction of the command amplitude (default 2 %)")
    cutoff_hz: float | None = Field(None, gt=0, description="low/high cut-off (default: reference-model bandwidth)")


class StabilityConfig(_Model):
    """Known constants of Theorem 1 (W_M and V_M are the ANN's, under controller.ann)."""

    eps_N: float = Field(0.02, ge=0, description="bound on the NN approximation error (default 0.02, b747)")
    b_x: float = Field(1.0, gt=0, description="radius of the set S_p where the approximation holds (default 1, b747)")
    C_m: float | None = Field(None, ge=0, description="bound on |x_m| (default: computed from A_m and the command)")

    @field_validator("eps_N", "b_x", "C_m")
    @classmethod
    def _at_most_1e100(cls, v: float | None) -> float | None:
        if v is not None and v > 1e100:
            raise ValueError(f"must be at most 1e+100 (Theorem 1 squares it), got {v:g}")
        return v


class Config(_Model):
    """The whole configuration of a simulation, and of training (``train``)."""

    seed: int = Field(
        0,
        ge=0,
        le=MAX_SEED,
        strict=True,
        description=f"seed of the ANN's V(0) and of training (an integer, 0 to {MAX_SEED})",
    )
    plant: PlantConfig = Field(default_factory=PlantConfig)
    baseline: BaselineConfig = Field(default_factory=BaselineConfig)
    controller: ControllerConfig = Field(default_factory=ControllerConfig)
    uncertainty: UncertaintyConfig = Field(default_factory=UncertaintyConfig)
    reference: ReferenceConfig = Field(default_factory=ReferenceConfig)
    actuator: ActuatorConfig = Field(default_factory=ActuatorConfig)
    sensors: SensorsConfig = Field(default_factory=SensorsConfig)
    setting: Literal["ideal", "limits", "real"] | None = Field(
        None,
        description="a comparison setting (lstmac.config.settings): ideal, limits, or real (limits with the plant's "
        "lag, delay and noise); replaces [actuator] saturation/lag and [sensors]",
    )
    simulation: SimulationConfig = Field(default_factory=SimulationConfig)
    metrics: MetricsConfig = Field(default_factory=MetricsConfig)
    train: TrainConfig = Field(default_factory=TrainConfig, description="training settings (lstmac train)")
    stability: StabilityConfig = Field(
        default_factory=StabilityConfig, description="known constants (lstmac stability)"
    )


# ----------------------------------------------------------------- loading
def _format_validation(exc: ValidationError, source: str) -> str:
    lines = [f"invalid configuration in {source}:"]
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        lines.append(f"  {loc}: {error_message(err)}")
    return "\n".join(lines)


def read_config_file(path: str | Path) -> dict[str, Any]:
    """Read a TOML (or JSON) file into a dict, with a clear error on malformed files."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read config file {path}: {exc.strerror or exc}") from None
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(raw.decode())
        else:
            data = tomllib.loads(raw.decode())
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"malformed config file {path}: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"config file {path} must hold a table at the top level")
    return data


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Merge nested dicts; values of ``override`` win.  Setting a preset drops the other source and vice versa."""
    out = copy.deepcopy(base)
    for key, val in override.items():
        if isinstance(val, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], val)
        else:
            out[key] = copy.deepcopy(val)
    return out


def _reconcile(data: dict[str, Any], override: dict[str, Any]) -> None:
    """A file that gives matrices or segments replaces the base's preset (and the reverse)."""
    plant_o, plant_d = override.get("plant", {}), data.get("plant", {})
    if isinstance(plant_o, dict) and isinstance(plant_d, dict):
        if "A_p" in plant_o and "preset" not in plant_o:
            plant_d.pop("preset", None)
        if plant_o.get("preset"):
            for k in ("A_p", "B_p", "C_p"):
                plant_d.pop(k, None)
    unc_o, unc_d = override.get("uncertainty", {}), data.get("uncertainty", {})
    if isinstance(unc_o, dict) and isinstance(unc_d, dict):
        if "segments" in unc_o and "preset" not in unc_o:
            unc_d.pop("preset", None)
        if unc_o.get("preset"):
            unc_d.pop("segments", None)


def resolve_config(*layers: dict[str, Any], source: str = "config") -> Config:
    """Validate the merge of several dict layers (later ones win)."""
    data: dict[str, Any] = {}
    for layer in layers:
        if not layer:
            continue
        merged = deep_merge(data, layer)
        _reconcile(merged, layer)
        data = merged
    try:
        return Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_validation(exc, source)) from None


def load_config(
    path: str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    base: dict[str, Any] | None = None,
    *,
    command: str | None = None,
) -> Config:
    """Load a config: ``base`` (experiment defaults), then the file, then ``overrides`` (CLI flags).

    With ``command`` (``simulate``, ``train``, ``train_saturation``) and no ``base``, the base is
    the experiment preset of the plant that the file and the flags choose
    (:func:`plant_experiment`): a plant preset brings its own schedule, command, design and ANN.
    """
    file_layer = read_config_file(path) if path is not None else None
    if base is None and command is not None:
        base = plant_experiment(chosen_plant([file_layer or {}, overrides or {}]), command)
    layers = [base or {}]
    sources = ["the defaults"]
    if file_layer is not None:
        layers.append(file_layer)
        sources.append(str(path))
    if overrides:
        layers.append(overrides)
        sources.append("the command-line options")
    return resolve_config(*layers, source=sources[-1] if len(sources) == 2 else " + ".join(sources))


#: plant preset -> command -> its experiment preset (``lstmac/config/presets/<name>.toml``): the
#: schedule, command, LQR weights and ANN that the plant is studied with.  ``lstmac simulate``,
#: ``train``, ``stability``, ``tune`` and ``benchmark`` all start from it, so that a plant preset
#: brings its own experiment everywhere.  A plant given by its matrices gets the b747's presets
#: (which set nothing for ``simulate`` and ``train``: the config models' defaults).
PLANT_EXPERIMENTS: dict[str, dict[str, str]] = {
    "b747": {
        "simulate": "simulate",
        "train": "train",
        "train_saturation": "train_saturation",
        "train_real": "train_real",
        "reproduce": "reproduce",
    },
    "wing-rock": {
        "simulate": "wing_rock",
        "train": "train_wing_rock",
        "train_saturation": "train_wing_rock_saturation",
        "train_real": "train_wing_rock_real",
        "reproduce": "train_wing_rock",
    },
}

#: the one setting -> preset map: a setting's training command, whose preset per plant is
#: ``PLANT_EXPERIMENTS[plant][command]`` (``lstmac train --setting``, the sweeps' cells and the training
#: chain's limits and real stages; the chain's ideal stage is the reproduction's recipe, ``reproduce``)
TRAIN_COMMANDS: dict[str, str] = {"ideal": "train", "limits": "train_saturation", "real": "train_real"}


def chosen_plant(layers: list[dict[str, Any]]) -> str | None:
    """The plant preset that config layers choose (the last one that says wins): a preset name, or
    None for a plant given by its matrices; ``"b747"`` (the default) when none says."""
    plant: str | None = "b747"
    for layer in layers:
        table = layer.get("plant") if isinstance(layer, dict) else None
        if isinstance(table, dict):
            if "preset" in table:
                plant = table["preset"] if isinstance(table["preset"], str) else None
            elif "A_p" in table:
                plant = None
    return plant


#: plants registered at run time (:func:`lstmac.config.assembly.register_plant`): name -> their experiment
#: (the config's tables but [plant])
REGISTERED_EXPERIMENTS: dict[str, dict[str, Any]] = {}


def plant_experiment(plant: str | None, command: str = "simulate") -> dict[str, Any]:
    """The experiment defaults of a plant preset for a command (see :data:`PLANT_EXPERIMENTS`; a plant
    of :func:`lstmac.config.assembly.register_plant`: its config's tables, for every command)."""
    if plant in REGISTERED_EXPERIMENTS:
        return {**copy.deepcopy(REGISTERED_EXPERIMENTS[plant]), "plant": {"preset": plant}}
    presets = PLANT_EXPERIMENTS.get(plant or "b747", PLANT_EXPERIMENTS["b747"])
    if command not in presets:
        if command.startswith("train_"):
            raise ConfigError(
                f"the {plant or 'b747'} plant has no training preset for the {command[6:]} setting (its presets: "
                f"{', '.join(presets)}); give the setting in a --config file"
            )
        raise ConfigError(f"unknown command {command!r} for the experiment presets; known: {', '.join(presets)}")
    return experiment_defaults(presets[command])


def experiment_defaults(name: str) -> dict[str, Any]:
    """The defaults of an experiment, from ``lstmac/config/presets/<name>.toml``."""
    try:
        text = resources.files("lstmac").joinpath("config", "presets", f"{name}.toml").read_text()
    except FileNotFoundError:
        raise ConfigError(f"unknown experiment {name!r}") from None
    return tomllib.loads(text)


def config_to_dict(config: Config | dict[str, Any]) -> dict[str, Any]:
    data = config.model_dump(mode="json") if isinstance(config, Config) else config
    return strip_none(data)


def dump_config(config: Config | dict[str, Any], path: str | Path) -> Path:
    """Write the resolved config as TOML (atomically); it loads back with ``--config``."""
    return write_toml(path, config_to_dict(config))
