"""File helpers: atomic writes, JSON that survives inf/NaN, run metadata."""

from __future__ import annotations

import datetime as _dt
import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
import tomli_w

from lstmac._version import __version__

__all__ = [
    "remove_if_empty",
    "atomic_write",
    "atomic_write_text",
    "write_json",
    "read_json",
    "run_metadata",
    "to_jsonable",
    "toml_text",
    "write_toml",
]


def atomic_write(path: str | os.PathLike, writer: Callable[[Any], None], mode: str = "w") -> Path:
    """Write a file atomically: ``writer(fh)`` fills a temporary file that then replaces ``path``.

    An interrupted write leaves the old file (or none), never a truncated one.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write(path, lambda fh: fh.write(text))


def remove_if_empty(path: str | os.PathLike) -> bool:
    """Take away a folder that holds nothing (one a failed start made); whether it did."""
    p = Path(path)
    try:
        if p.is_dir() and not any(p.iterdir()):
            p.rmdir()
            return True
    except OSError:
        pass
    return False


def to_jsonable(obj: Any) -> Any:
    """Convert NumPy types, tuples and non-finite floats (to ``null``) for strict JSON."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        val = float(obj)
        return val if math.isfinite(val) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def write_json(path: str | os.PathLike, data: Any) -> Path:
    text = json.dumps(to_jsonable(data), indent=2, allow_nan=False)
    return atomic_write_text(path, text + "\n")


def strip_none(obj: Any) -> Any:
    """The same nested dicts and lists without ``None`` values (TOML has no null)."""
    if isinstance(obj, dict):
        return {k: strip_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list):
        return [strip_none(v) for v in obj]
    return obj


def toml_text(data: dict[str, Any]) -> str:
    """A dict as TOML text (``None`` values are left out: TOML has no null)."""
    return tomli_w.dumps(strip_none(to_jsonable(data)))


def write_toml(path: str | os.PathLike, data: dict[str, Any]) -> Path:
    """Write a dict as TOML, atomically (``None`` values are left out: TOML has no null)."""
    return atomic_write_text(path, toml_text(data))


def read_json(path: str | os.PathLike) -> Any:
    with open(path) as fh:
        return json.load(fh)


#: where :func:`git_revision` keeps the revision it read first, for this process and the processes it starts
GIT_REVISION_ENV = "LSTMAC_GIT_REVISION"


def git_revision() -> str | None:
    """The git revision of the source tree lstmac runs from (with ``-dirty``), or None.

    It is read once per process tree: the first call reads git and keeps the answer in the environment
    (``LSTMAC_GIT_REVISION``), which this process's later calls and the worker processes it starts (a
    local Dask cluster's) read back.  A run folder thus names the revision its command started from,
    even when the tree moves on (a commit) while a long campaign runs; the command line reads it
    before any work.
    """
    kept = os.environ.get(GIT_REVISION_ENV)
    if kept is not None:
        return kept or None
    rev = _read_git_revision()
    os.environ[GIT_REVISION_ENV] = rev or ""
    return rev


def _read_git_revision() -> str | None:
    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if rev.returncode != 0:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=5,
        )
        return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


def run_metadata(seed: int | None = None, **extra: Any) -> dict[str, Any]:
    """What a run folder records about how it was produced."""
    meta = {
        "lstmac_version": __version__,
        "git_revision": git_revision(),
        "seed": seed,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "python": sys.version.split()[0],
        "jax_version": jax.__version__,
        "command": " ".join(sys.argv),
    }
    meta.update(extra)
    return meta
