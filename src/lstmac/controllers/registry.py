"""The controller registry: a kind maps to its component class, its pydantic config model and
its default TOML beside its code.

A controller kind is a key such as ``ann``, ``lstm`` or ``oracle``.  A loop is described by
its components joined with ``+`` (``ann+lstm``); ``baseline`` is the LQR alone (no
component).  Each kind's values come from the table ``[controller.<kind>]`` of a config file,
validated by the class's ``Config`` model on top of the defaults in ``<kind>.toml``
next to its module (which holds only what differs from the pydantic defaults).

Adding a controller is one new file and one line in :data:`BUILTIN` (or a call to
:func:`register` from your own code); nothing else changes (see docs/controllers.md).
"""

from __future__ import annotations

import importlib
import sys
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from lstmac._errors import ConfigError
from lstmac._strict import format_errors
from lstmac.core.component import BuildContext, Component
from lstmac.core.planner import Planner

__all__ = [
    "BUILTIN",
    "register",
    "get",
    "kinds",
    "model_kinds",
    "parse_kind",
    "config_for",
    "build_component",
    "default_toml",
]

#: kind -> "module:Class" of the built-in controllers (imported on first use).
BUILTIN: dict[str, str] = {
    "ann": "lstmac.controllers.ann:AdaptiveNN",
    "lstm": "lstmac.controllers.compensator:Compensator",
    "gru": "lstmac.controllers.compensator:GRUCompensator",
    "oracle": "lstmac.bounds.oracle:Oracle",
    "oracle-measured": "lstmac.bounds.oracle:MeasuredOracle",
    "mpc": "lstmac.bounds.mpc:MPC",
    "mpc-measured": "lstmac.bounds.mpc:MeasuredMPC",
    "clairvoyant": "lstmac.bounds.clairvoyant:Clairvoyant",
    "mrac": "lstmac.controllers.mrac:MRAC",
    "cl-mrac": "lstmac.controllers.cl_mrac:ConcurrentLearningMRAC",
    "deep-mrac": "lstmac.controllers.deep_mrac:DeepMRAC",
    "l1": "lstmac.controllers.l1:L1Adaptive",
    "lb-lstm": "lstmac.controllers.lb_lstm:LyapunovLSTM",
    "indi": "lstmac.controllers.indi:INDI",
    "eso": "lstmac.controllers.eso:ExtendedStateObserver",
    "kf-dob": "lstmac.controllers.kf_dob:KalmanDisturbanceObserver",
}

#: a registered kind: a component the loop runs, or a planner (``clairvoyant``) whose player it runs
Kind = type[Component] | type[Planner]

_REGISTERED: dict[str, Kind] = {}

#: The LQR baseline alone: a loop with no component.
BASELINE = "baseline"


def register(cls: Kind) -> Kind:
    """Register a component class (or a :class:`~lstmac.core.planner.Planner`) under ``cls.kind``
    (usable as a class decorator).

    The class needs ``kind``, ``Config`` (a pydantic model: its ``[controller.<kind>]`` table)
    and ``from_config``.
    """
    if not isinstance(cls, type) or not issubclass(cls, (Component, Planner)):
        raise ConfigError(f"register() takes a Component (or Planner) subclass, got {cls!r}")
    kind = getattr(cls, "kind", "")
    if not isinstance(kind, str) or not kind or "+" in kind or kind == BASELINE or kind != kind.strip():
        raise ConfigError(f"{cls.__name__} needs a kind name without '+' (and not {BASELINE!r}), got {kind!r}")
    model = getattr(cls, "Config", None)
    if not (isinstance(model, type) and issubclass(model, BaseModel)):
        raise ConfigError(f"{cls.__name__}.Config must be a pydantic model")
    cls.Config = model
    _REGISTERED[kind] = cls
    return cls


def kinds() -> list[str]:
    """Every registered controller kind."""
    return sorted({*BUILTIN, *_REGISTERED})


def get(kind: str) -> Kind:
    """The component (or planner) class of a kind."""
    if kind in _REGISTERED:
        return _REGISTERED[kind]
    if kind not in BUILTIN:
        raise ConfigError(f"unknown controller kind {kind!r}; registered: {', '.join(kinds())}")
    module, name = BUILTIN[kind].split(":")
    cls = getattr(importlib.import_module(module), name)
    _REGISTERED[kind] = cls
    return cls


def model_kinds() -> list[str]:
    """The kinds that run a trained model folder (their config has a ``model`` entry: ``lstm``, ``gru``)."""
    return [k for k in kinds() if "model" in get(k).Config.model_fields]


def parse_kind(spec: str) -> tuple[str, ...]:
    """``"ann+lstm"`` -> ``("ann", "lstm")``; ``"baseline"`` -> ``()``.  Unknown kinds are errors."""
    if not isinstance(spec, str):
        raise ConfigError(f"a controller must be a string of kinds joined by '+' (e.g. ann+lstm), got {spec!r}")
    spec = spec.strip()
    if spec == BASELINE:
        return ()
    parts = tuple(p.strip() for p in spec.split("+"))
    if not all(parts):
        raise ConfigError(f"malformed controller {spec!r}: kinds joined by '+', e.g. ann+lstm")
    if len(set(parts)) != len(parts):
        raise ConfigError(f"controller {spec!r} names a kind twice")
    bounds = [p for p in parts if getattr(get(p), "sees_truth", False)]
    if bounds and len(parts) > 1:
        raise ConfigError(
            f"controller {spec!r} composes the bound {bounds[0]!r} with other kinds: a bound (oracle, "
            "oracle-measured, mpc, mpc-measured, clairvoyant) knows the true f and is the whole input on "
            "its own, so it runs alone (e.g. --controller " + bounds[0] + ")"
        )
    return parts


def default_toml(kind: str) -> Path | None:
    """The defaults TOML beside the kind's module (``<kind>.toml``), if there is one."""
    cls = get(kind)
    module = sys.modules.get(cls.__module__)
    path = getattr(module, "__file__", None)
    if path is None:
        return None
    toml = Path(path).with_name(f"{kind}.toml")
    return toml if toml.exists() else None


def _defaults(kind: str) -> dict[str, Any]:
    path = default_toml(kind)
    if path is None:
        return {}
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"malformed defaults {path}: {exc}") from None
    return data


def config_for(kind: str, values: Mapping[str, Any] | BaseModel | None = None) -> BaseModel:
    """The validated config of a kind (its ``[controller.<kind>]`` table): its TOML defaults, then
    ``values`` (a mapping, or a model of the kind) on top."""
    if not isinstance(kind, str):
        raise ConfigError(f"a controller kind must be a string, got {kind!r}")
    cls = get(kind)
    if isinstance(values, cls.Config):
        return values
    if values is not None and not isinstance(values, (Mapping, BaseModel)):
        raise ConfigError(
            f"the values of [controller.{kind}] must be a table (a mapping of names to values), "
            f"got {type(values).__name__ if not isinstance(values, type) else values!r}"
        )
    data = {**_defaults(kind), **(values.model_dump() if isinstance(values, BaseModel) else dict(values or {}))}
    try:
        return cls.Config.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"invalid [controller.{kind}]: {format_errors(exc)}") from None


def build_component(
    kind: str, values: Mapping[str, Any] | BaseModel | None, build: BuildContext
) -> Component | Planner:
    """Build one component (or planner) of a kind from its config values."""
    return get(kind).from_config(config_for(kind, values), build)
