"""Tuned tables: the values ``lstmac tune`` found, which ``lstmac benchmark`` reads.

A tuned file is TOML with one table per plant preset, comparison setting, controller kind and
component kind, ``[<plant>.<setting>.<kind>.<component>]``, holding that component's config
values (``lstmac/config/presets/tuned.toml`` holds the values measured for docs/benchmark.md).
A whole file is checked when it is read, before any work: a plant, setting, kind or component
that matches nothing, a value that is not a table, or a value its component refuses, is an
error that names the table, never silently ignored.
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from lstmac._errors import ConfigError, LstmacError
from lstmac.config.settings import SETTINGS
from lstmac.controllers.registry import config_for, parse_kind
from lstmac.core.plant import PLANT_PRESETS
from lstmac.store.io import atomic_write_text, toml_text

__all__ = ["DEFAULT_TUNED", "read_tuned", "check_tuned", "tuned_tables", "merge_tuned", "check_merge_target"]

#: the package's tuned values (docs/benchmark.md).
DEFAULT_TUNED = "lstmac/config/presets/tuned.toml"


def check_tuned(data: Any, source: str) -> dict[str, Any]:
    """Check a whole tuned table (see the module docstring) and return it as plain dicts.

    Raises:
        ConfigError: naming the first table that matches nothing or holds a refused value.
    """

    def table(value: Any, where: str, what: str) -> Mapping[str, Any]:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{source}: [{where}] must be a table of {what}, got {value!r:.60}")
        return value

    out: dict[str, Any] = {}
    for plant, per_plant in table(data, "(top level)", "plant presets").items():
        if plant not in PLANT_PRESETS:
            raise ConfigError(f"{source}: [{plant}] names no plant preset; known: {', '.join(sorted(PLANT_PRESETS))}")
        for setting, per_setting in table(per_plant, plant, "settings (ideal, limits, real)").items():
            if setting not in SETTINGS:
                raise ConfigError(f"{source}: [{plant}.{setting}] names no setting; known: {', '.join(SETTINGS)}")
            for kind, per_kind in table(per_setting, f"{plant}.{setting}", "controller kinds").items():
                try:
                    comps = parse_kind(kind)
                except LstmacError as exc:
                    raise ConfigError(f"{source}: [{plant}.{setting}.{kind}] names no controller: {exc}") from None
                where = f"{plant}.{setting}.{kind}"
                for comp, values in table(per_kind, where, f"component tables ({', '.join(comps) or 'none'})").items():
                    if comp not in comps:
                        raise ConfigError(
                            f"{source}: [{where}.{comp}]: {comp} is not a component of {kind} (its "
                            f"components: {', '.join(comps) or 'none'})"
                        )
                    values = table(values, f"{where}.{comp}", f"{comp} values")
                    try:
                        config_for(comp, dict(values))
                    except LstmacError as exc:
                        raise ConfigError(f"{source}: [{where}.{comp}]: {exc}") from None
                    out.setdefault(plant, {}).setdefault(setting, {}).setdefault(kind, {})[comp] = dict(values)
    return out


def read_tuned(path: str | Path | None = None) -> tuple[dict[str, Any], str]:
    """A whole tuned file, checked: ``(tables, source)``; the package's tuned.toml when ``path`` is None."""
    if path is None:
        text = resources.files("lstmac").joinpath("config", "presets", "tuned.toml").read_text()
        source = DEFAULT_TUNED
    else:
        p = Path(path)
        if p.is_dir():
            raise ConfigError(
                f"the tuned values {p} are a folder; give a tuned TOML file (lstmac tune writes DIR/tuned.toml)"
            )
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"cannot read the tuned values {p}: {getattr(exc, 'strerror', None) or exc}") from None
        source = str(p)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"malformed tuned values {source}: {exc}") from None
    return check_tuned(data, source), source


def tuned_tables(plant: str, setting: str, path: str | Path | None = None) -> dict[str, Any]:
    """The tuned values ``{kind: {component: values}}`` of a plant and setting (``{}`` where
    nothing was tuned), from a tuned file (the package's by default), the whole file checked."""
    data, _ = read_tuned(path)
    return data.get(plant, {}).get(setting, {})


def check_merge_target(target: str | Path) -> Path:
    """A file that tuned tables can be merged into: a TOML file of tuned tables, or a new file in a
    writable folder.  Checked before any search, so that a bad target costs nothing."""
    p = Path(target)
    if p.is_dir():
        raise ConfigError(
            f"--merge-into {p} is a folder; give a tuned TOML file (e.g. src/lstmac/config/presets/tuned.toml)"
        )
    if p.exists():
        try:
            data = tomllib.loads(p.read_text())
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"--merge-into {p} cannot be read: {getattr(exc, 'strerror', None) or exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"--merge-into {p} is not valid TOML: {exc}") from None
        try:
            check_tuned(data, f"--merge-into {p}")
        except ConfigError as exc:
            raise ConfigError(
                f"{exc} (--merge-into takes a file of tuned tables [<plant>.<setting>.<kind>.<component>])"
            ) from None
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise ConfigError(f"--merge-into {p}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ConfigError(f"--merge-into {p} cannot be written")
    return p


def merge_tuned(target: str | Path, tuned: Mapping[str, Any]) -> Path:
    """Merge tuned tables into a tuned file (its comment lines kept at the top), atomically; the
    kinds it gives replace the file's, the others stay."""
    p = check_merge_target(target)
    head = ""
    old: dict[str, Any] = {}
    if p.exists():
        text = p.read_text()
        head = "".join(line for line in text.splitlines(keepends=True) if line.startswith("#"))
        old = tomllib.loads(text)
    for plant, per in tuned.items():
        for setting, kinds in per.items():
            old.setdefault(plant, {}).setdefault(setting, {}).update(kinds)
    check_tuned(old, str(p))
    atomic_write_text(p, head + toml_text(old))
    return p


def keep_better(
    plant: str, setting: str, kind: str, earlier: dict | None, found: dict, folder: Path, dt: float = 0.01
) -> dict:
    """The search's best against the values the package had (tuned.toml): the lower objective J on the
    training schedules wins (as if the earlier values had been one more trial), so a new search never
    makes a peer weaker by its own measure.  Returns both J and which was kept."""
    from lstmac.experiments.objective import tuning_objective

    j_found = json.loads((folder / f"trials_{plant}_{setting}_{kind}.json").read_text())["best_value"]
    if not earlier or earlier == found:
        return {"search": j_found, "earlier": None, "kept": "search"}
    j_earlier = tuning_objective(kind, earlier, plant=plant, setting=setting, dt=dt)
    return {"search": j_found, "earlier": j_earlier, "kept": "earlier" if j_earlier < j_found else "search"}
