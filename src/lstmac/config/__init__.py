"""Configuration: the schema (:mod:`lstmac.config.schema`: pydantic models, TOML loading and writing)
and the assembly (:mod:`lstmac.config.assembly`: the objects a config describes), in one namespace.

Library code imports the part it needs; this module is the user-facing entry point
(``from lstmac.config import load_config, build``).
"""

from lstmac.config.assembly import (
    Experiment,
    build,
    build_actuator,
    build_ann,
    build_plant,
    build_reference,
    build_sensors,
    build_uncertainty,
    default_duration,
)
from lstmac.config.schema import (
    MAX_SEED,
    ActuatorConfig,
    BaselineConfig,
    Config,
    ControllerConfig,
    LimitsConfig,
    MetricsConfig,
    PlantConfig,
    ReferenceConfig,
    SegmentConfig,
    SensorsConfig,
    SimulationConfig,
    StabilityConfig,
    UncertaintyConfig,
    config_to_dict,
    deep_merge,
    dump_config,
    experiment_defaults,
    load_config,
    read_config_file,
    resolve_config,
)

__all__ = [
    "ActuatorConfig",
    "BaselineConfig",
    "Config",
    "ControllerConfig",
    "Experiment",
    "LimitsConfig",
    "MAX_SEED",
    "MetricsConfig",
    "PlantConfig",
    "ReferenceConfig",
    "SegmentConfig",
    "SensorsConfig",
    "SimulationConfig",
    "StabilityConfig",
    "UncertaintyConfig",
    "build",
    "build_actuator",
    "build_ann",
    "build_plant",
    "build_reference",
    "build_sensors",
    "build_uncertainty",
    "config_to_dict",
    "deep_merge",
    "default_duration",
    "dump_config",
    "experiment_defaults",
    "load_config",
    "read_config_file",
    "resolve_config",
]
