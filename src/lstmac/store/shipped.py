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
import shutil
import tempfile
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lstmac._errors import CheckpointError, ConfigError

__all__ = ["ShippedModel", "ship", "shipped_models", "shipped_models_in", "shipped_model", "shipped_root"]

#: an environment variable that points at another folder of shipped models (its index.toml)
ROOT_VARIABLE = "LSTMAC_SHIPPED_MODELS"

_KEYS = ("kind", "plant", "setting", "row", "command", "models")
#: what a shipped model folder holds (a training's logs and curves stay in its run folder); config.toml
#: (the training's resolved config) where the model folder has one
MODEL_FILES = ("model.json", "weights.eqx")
OPTIONAL_FILES = ("config.toml",)
#: the index's opening comment, kept when :func:`ship` rewrites it
INDEX_HEADER = """# The learned controllers that ship with lstmac: `lstmac models` lists them, `--model NAME` runs them.
# One table per name (written by lstmac.store.shipped.ship; python benchmarks/ship_models.py):
#
#   [b747-real]
#   kind = "lstm"                 # the controller kind it runs as
#   plant = "b747"
#   setting = "real"
#   row = "lstm (warm, residual+error)"     # the campaign row it is the best of
#   command = "lstmac compare campaigns/residual.toml --out runs/residual"
#   models = ["b747-real/seed-0", "b747-real/seed-1", "b747-real/seed-2"]   # folders beside this file
"""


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
    return shipped_models_in(shipped_root())


def shipped_models_in(root: Path) -> list[ShippedModel]:
    """Every controller of the index in ``root``, in its order."""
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


def ship(
    name: str,
    *,
    kind: str,
    plant: str,
    setting: str,
    row: str,
    command: str,
    folders: Sequence[str | os.PathLike],
    root: str | os.PathLike | None = None,
) -> ShippedModel:
    """Ship trained model folders under a name: copy each (its :data:`MODEL_FILES`, and config.toml) into ``root/name/seed-<i>``
    and write the name's table into ``root/index.toml`` (a name shipped before is replaced, the others kept).

    Arguments:
        name: the name ``--model`` takes (letters, digits, ``-``, ``_``, ``.``).
        kind, plant, setting: the controller kind it runs as, and where it runs.
        row: the campaign row it is the best of; command: the command that trained it.
        folders: the model folders, one per training seed, in order.
        root: the shipped models' folder (default :func:`shipped_root`).

    Returns:
        The shipped model, read back from the index.
    """
    if not name or not all(ch.isalnum() or ch in "-_." for ch in name) or name.startswith("."):
        raise ConfigError(f"a shipped model's name takes letters, digits, '-', '_' and '.': got {name!r}")
    if not folders:
        raise ConfigError(f"shipping {name}: no model folders given")
    base = Path(root) if root is not None else shipped_root()
    for folder in map(Path, folders):
        missing = [f for f in MODEL_FILES if not (folder / f).is_file()]
        if missing:
            raise CheckpointError(f"shipping {name}: {folder} is not a model folder (it lacks {', '.join(missing)})")
    base.mkdir(parents=True, exist_ok=True)
    staged = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=base))
    staged.chmod(0o755)
    try:
        for i, folder in enumerate(map(Path, folders)):
            (staged / f"seed-{i}").mkdir()
            for f in (*MODEL_FILES, *(g for g in OPTIONAL_FILES if (folder / g).is_file())):  # readable by all
                shutil.copyfile(folder / f, staged / f"seed-{i}" / f)
                (staged / f"seed-{i}" / f).chmod(0o644)
        index = base / "index.toml"
        entries = tomllib.loads(index.read_text()) if index.is_file() else {}
        entries[name] = {
            "kind": kind,
            "plant": plant,
            "setting": setting,
            "row": row,
            "command": command,
            "models": [f"{name}/seed-{i}" for i in range(len(folders))],
        }
        target = base / name
        old = base / f".{name}.old"
        if target.exists():
            shutil.rmtree(old, ignore_errors=True)
            target.rename(old)
        staged.rename(target)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(staged, ignore_errors=True)
        raise
    from lstmac.store.io import atomic_write_text, toml_text

    atomic_write_text(index, INDEX_HEADER + "".join(f"\n{toml_text({k: v})}" for k, v in entries.items()))
    return next(m for m in shipped_models_in(base) if m.name == name)
