"""The learned controllers that ship with the package (``lstmac models``, ``--model NAME``).

``store/shipped/index.toml`` names each shipped controller: the controller kind it runs as, its plant
and setting, the campaign row it is the best of, the command that trained it, and its model folders
(one per training seed) beside the index.  A name runs wherever a model folder does: ``lstmac simulate
--model NAME`` runs the first seed's model, ``lstmac benchmark --model NAME`` the row once per model,
the row the median over them.  The fingerprint of a shipped controller is the SHA-256 over its model
folders' weight checksums, in order.
"""

from __future__ import annotations

import hashlib
import json
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lstmac._errors import CheckpointError, ConfigError

__all__ = ["ShippedModel", "shipped_models", "shipped_model", "shipped_root"]

#: an environment variable that points at another folder of shipped models (its index.toml)
ROOT_VARIABLE = "LSTMAC_SHIPPED_MODELS"

_KEYS = ("kind", "plant", "setting", "row", "command", "models")


def shipped_root() -> Path:
    """The folder of the shipped models: the package's, or ``$LSTMAC_SHIPPED_MODELS``."""
    other = os.environ.get(ROOT_VARIABLE)
    return Path(other) if other else Path(__file__).with_name("shipped")


@dataclass(frozen=True)
class ShippedModel:
    """One shipped controller (see the module docstring)."""

    name: str
    kind: str
    plant: str
    setting: str
    row: str
    command: str
    folders: tuple[Path, ...]

    @property
    def fingerprint(self) -> str:
        """SHA-256 over the model folders' weight checksums (``model.json``'s ``weights_sha256``), in order."""
        h = hashlib.sha256()
        for folder in self.folders:
            try:
                meta = json.loads((folder / "model.json").read_text())
                h.update(str(meta["weights_sha256"]).encode())
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise CheckpointError(
                    f"the shipped model {self.name}: {folder} is not a model folder ({exc})"
                ) from None
        return h.hexdigest()

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "kind": self.kind,
            "plant": self.plant,
            "setting": self.setting,
            "row": self.row,
            "command": self.command,
            "seeds": len(self.folders),
            "fingerprint": self.fingerprint,
        }


def shipped_models() -> list[ShippedModel]:
    """Every shipped controller, in the order of the index."""
    root = shipped_root()
    index = root / "index.toml"
    try:
        data = tomllib.loads(index.read_text())
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"the index of the shipped models {index} is malformed: {exc}") from None
    out = []
    for name, entry in data.items():
        if not isinstance(entry, dict):
            raise ConfigError(f"{index}: [{name}] must be a table")
        missing = [k for k in _KEYS if k not in entry]
        if missing:
            raise ConfigError(f"{index}: [{name}] lacks {', '.join(missing)}")
        models = entry["models"]
        if not isinstance(models, list) or not models or not all(isinstance(m, str) for m in models):
            raise ConfigError(f"{index}: [{name}] models must be a non-empty list of folders")
        out.append(
            ShippedModel(
                str(name),
                str(entry["kind"]),
                str(entry["plant"]),
                str(entry["setting"]),
                str(entry["row"]),
                str(entry["command"]),
                tuple(root / m for m in models),
            )
        )
    return out


def shipped_model(name: str) -> ShippedModel | None:
    """The shipped controller of that name, or None."""
    return next((m for m in shipped_models() if m.name == name), None)
