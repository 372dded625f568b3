"""Output folders that lose nothing: one writer at a time, a record of what produced them, resumable units.

A :class:`RunFolder` is the ``--out`` folder of a command while it runs:

* **a lock** (an exclusive ``flock`` on the folder itself, so that locking writes no file): a
  second process that opens the same folder is refused at once.  The lock goes with the process
  that holds it, however it ends (even ``kill -9``); within one process a folder can be opened
  again (a study inside a command), which shares the lock;
* **a manifest** (``manifest.json``): the command and its identity (every input that decides
  its numbers), the finished units, the files the run wrote, and whether it is complete.  A
  second run with another command or other inputs is refused, naming what differs, unless it
  is asked to replace the folder (``overwrite``), which first deletes every file the old
  manifest lists, so that no stale file is ever left beside a new report;
* **units** (``units/<name>.json``): each finished unit of work (a controller in a setting, a
  tuning search) is saved atomically as it finishes, then listed in the manifest; a resumed run
  (``resume``) takes the finished units back and computes only the others, so its files are
  those of an uninterrupted run.

Where a run stands, for each case of ``resume`` and ``overwrite``:

=========================  ==============  =================  =================
folder holds               neither         ``resume``         ``overwrite``
=========================  ==============  =================  =================
nothing (or other files)   start           start              start
this run, unfinished       refused         continue           delete, start
this run, complete         refused         reuse the units    delete, start
another run                refused         refused            delete, start
lstmac files, no manifest  refused         refused            delete, start
=========================  ==============  =================  =================
"""

from __future__ import annotations

import json
import os
import shutil
import threading
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from lstmac._errors import LstmacError, RunFolderError
from lstmac._faults import fault_point
from lstmac._threads import Watchdog
from lstmac.store.io import read_json, remove_if_empty, to_jsonable, write_json

try:  # POSIX; elsewhere the folder is not locked (the manifest checks still hold)
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

__all__ = [
    "RunFolder",
    "RunFolderError",
    "MANIFEST",
    "MARKERS",
    "lock_folder",
    "owner_of",
    "read_units",
    "refuse_foreign",
]

MANIFEST = "manifest.json"
UNITS = "units"
MANIFEST_FORMAT = 2

#: what each earlier manifest format's units hold that this lstmac does not read
_OLD_FORMATS = {
    1: "its units hold the metrics under their names before one set of names (peak_dudt, tv_u, rate_sat, "
    "angles in degrees under the bare names; CHANGELOG.md)",
}


def _format_hint(manifest: Any) -> str:
    fmt = manifest.get("format") if isinstance(manifest, dict) else None
    if fmt in _OLD_FORMATS:
        return f" (format {fmt}, this lstmac reads {MANIFEST_FORMAT}: {_OLD_FORMATS[fmt]})"
    return ""


#: folders this process holds: resolved path -> [file descriptor, count]
_HELD: dict[Path, list[int]] = {}
_HELD_LOCK = threading.Lock()


def _acquire(folder: Path) -> None:
    key = folder.resolve()
    with _HELD_LOCK:
        if key in _HELD:
            _HELD[key][1] += 1
            return
        fd = os.open(folder, os.O_RDONLY)
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise RunFolderError(
                    f"another lstmac process is writing to {folder} (it holds the folder's lock): "
                    "wait for it to finish, or choose another --out"
                ) from None
        _HELD[key] = [fd, 1]


def _release(folder: Path) -> None:
    key = folder.resolve()
    with _HELD_LOCK:
        held = _HELD.get(key)
        if held is None:
            return
        held[1] -= 1
        if held[1] == 0:
            os.close(held[0])  # closing the descriptor releases the flock
            del _HELD[key]


#: the files and folders that mark each command's output folder (what another command must not write into)
MARKERS: dict[str, tuple[str, ...]] = {
    "train": ("checkpoint", "training_log.csv", "normalisation.json", "model/model.json", "seed-*/model"),
    "simulate": ("trajectory.csv", "metrics.json"),
    "sweep": ("sweep.json", "cells"),
    "reproduce": ("comparison.json", "studies.json"),
}


def owner_of(folder: str | os.PathLike) -> str | None:
    """The command whose output ``folder`` holds (by its marker files), or None for an empty or foreign folder."""
    path = Path(folder)
    if not path.is_dir():
        return None
    manifest = path / MANIFEST
    if manifest.is_file():
        try:
            cmd = read_json(manifest).get("command")
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
            cmd = None
        return str(cmd) if cmd else "an lstmac command"
    for command, marks in MARKERS.items():
        if any(next(iter(path.glob(mark)), None) is not None for mark in marks):
            return command
    return None


def refuse_foreign(folder: str | os.PathLike, command: str, *, also: Sequence[str] = ()) -> None:
    """Raise :class:`RunFolderError` if ``folder`` holds the output of another command than ``command``
    (or ``also``): nothing a command wrote is overwritten by another."""
    owner = owner_of(folder)
    if owner is not None and owner != command and owner not in also:
        raise RunFolderError(
            f"{folder} holds the output of `lstmac {owner}`, not of `lstmac {command}`: choose another --out "
            "(nothing there is overwritten)"
        )


class lock_folder:  # noqa: N801 - a context manager used like a function
    """Hold ``folder``'s lock (made if needed) for the duration of a ``with`` block: the commands
    that keep their own records (``simulate``, ``train``, ``reproduce``, ``stability``) take only the lock."""

    def __init__(self, folder: str | os.PathLike) -> None:
        self.folder = Path(folder)

    def __enter__(self) -> Path:
        _make(self.folder)
        _acquire(self.folder)
        return self.folder

    def __exit__(self, *exc: Any) -> None:
        _release(self.folder)


def _make(folder: Path) -> None:
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"--out {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"cannot make the output folder {folder}: {exc.strerror or exc}") from None


def _differences(old: Any, new: Any, prefix: str = "", depth: int = 2) -> list[str]:
    """The keys (dotted, at most ``depth`` deep) where two identities differ."""
    if isinstance(old, dict) and isinstance(new, dict) and depth > 0:
        out: list[str] = []
        for key in sorted(set(old) | set(new)):
            out += _differences(old.get(key), new.get(key), f"{prefix}{key}.", depth - 1)
        return out
    return [] if old == new else [prefix.rstrip(".") or "(all)"]


def read_units(folder: str | os.PathLike, command: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """Another run folder's identity and finished units, read without taking the folder (no lock, nothing
    written), for a run that reuses what it computed.

    Arguments:
        folder: the run folder to read.
        command: the command whose output it must hold.

    Returns:
        ``(manifest, {unit name: its saved data})``; a unit whose file is unreadable is left out.
    """
    path = Path(folder)
    manifest_path = path / MANIFEST
    if not path.exists():
        raise RunFolderError(f"{folder} does not exist")
    if not path.is_dir():
        raise RunFolderError(f"{folder} is not a folder")
    if not manifest_path.is_file():
        owner = owner_of(path)
        if owner is not None and owner != command:
            raise RunFolderError(f"{folder} holds the output of `lstmac {owner}`, not of `lstmac {command}`")
        raise RunFolderError(f"{folder} is not an lstmac run folder (it has no {MANIFEST})")
    try:
        manifest = read_json(manifest_path)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RunFolderError(f"{manifest_path} is corrupt ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != MANIFEST_FORMAT:
        raise RunFolderError(f"{manifest_path} is not a manifest this lstmac reads{_format_hint(manifest)}")
    if manifest.get("command") != command:
        raise RunFolderError(
            f"{folder} holds the output of `lstmac {manifest.get('command')}`, not of `lstmac {command}`"
        )
    units: dict[str, Any] = {}
    for name in manifest.get("units", []):
        try:
            units[name] = read_json(path / RunFolder._unit_file(name))["data"]
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return manifest, units


class RunFolder:
    """An output folder owned by one run of one command (see the module docstring).

    Arguments:
        path: the folder (made if needed).
        command: the command's name (``"tune"``, ``"benchmark"``).
        identity: every input that decides the run's numbers (JSON-able).
        resume: continue (or reuse) a run of the same command and identity.
        overwrite: replace whatever lstmac run the folder holds.
        outputs: glob patterns of the files this command writes, to recognise a folder written
            before manifests existed.

    Use it as a context manager: the lock is held inside the ``with`` block.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        command: str,
        identity: Mapping[str, Any],
        resume: bool = False,
        overwrite: bool = False,
        outputs: Sequence[str] = (),
    ) -> None:
        if resume and overwrite:
            raise RunFolderError("give --resume or --overwrite, not both")
        self.path = Path(path)
        self.command = command
        self.identity = to_jsonable(dict(identity))
        self.resume = bool(resume)
        self.overwrite = bool(overwrite)
        self.outputs = tuple(outputs)
        self.replaced: list[str] = []
        self._manifest: dict[str, Any] = {}
        self._entered = False
        self._created = False
        self._started = False  # this run wrote a fresh manifest (it did not continue one)
        self._watchdog: Watchdog | None = None  # reports a run whose units stop finishing

    # ------------------------------------------------------------ opening
    def __enter__(self) -> RunFolder:
        self._created = not self.path.exists()
        _make(self.path)
        _acquire(self.path)
        try:
            self._open()
        except BaseException:
            _release(self.path)
            raise
        self._entered = True
        self._watchdog = Watchdog(f"lstmac {self.command} in {self.path}").__enter__()
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self._entered = False
        if self._watchdog is not None:
            self._watchdog.__exit__(None, None, None)
            self._watchdog = None
        try:
            if (
                exc_type is not None
                and self._started
                and not self._manifest.get("units")
                and not self._manifest.get("files")
            ):
                # a start that failed before any unit: the folder is left as this run found it, so that the
                # same command, once the fault is fixed, is not refused as "an unfinished run"
                (self.path / MANIFEST).unlink(missing_ok=True)
                if self._created:
                    remove_if_empty(self.path)
        finally:
            _release(self.path)

    def _fresh(self) -> dict[str, Any]:
        return {
            "format": MANIFEST_FORMAT,
            "command": self.command,
            "identity": self.identity,
            "units": [],
            "files": [],
            "complete": False,
        }

    def _read_manifest(self) -> dict[str, Any] | None:
        path = self.path / MANIFEST
        if not path.exists():
            return None
        try:
            data = read_json(path)
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            if self.overwrite:
                return {"files": [], "units": []}
            raise RunFolderError(
                f"{path} is corrupt ({exc}): pass --overwrite to replace the folder's run, or choose another --out"
            ) from None
        if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
            if self.overwrite:
                return {"files": [], "units": []}
            raise RunFolderError(
                f"{path} is not a manifest this lstmac reads{_format_hint(data)}: pass --overwrite to replace "
                "the folder's run, or choose another --out"
            )
        return data

    def _old_outputs(self) -> list[str]:
        found = {
            p.relative_to(self.path).as_posix()
            for pattern in self.outputs
            for p in self.path.glob(pattern)
            if p.is_file()
        }
        return sorted(found)

    def _open(self) -> None:
        old = self._read_manifest()
        if old is None and not self.overwrite:
            refuse_foreign(self.path, self.command)
        if old is None:
            stale = self._old_outputs()
            if stale and not self.overwrite:
                shown = ", ".join(stale[:4]) + (f" and {len(stale) - 4} more" if len(stale) > 4 else "")
                raise RunFolderError(
                    f"{self.path} holds files of an lstmac run without a manifest ({shown}): choose "
                    "another --out, or pass --overwrite to replace them"
                )
            self._clear({"files": stale, "units": []})
            self._manifest = self._fresh()
            self._write()
            self._started = True
            return
        same = old.get("command") == self.command and to_jsonable(old.get("identity")) == self.identity
        what = f"`lstmac {old.get('command')}`"
        if self.overwrite:
            self._clear(old)
            self._manifest = self._fresh()
            self._write()
            self._started = True
            return
        if not same:
            if old.get("command") != self.command:
                detail = f"the output of {what}, not of `lstmac {self.command}`"
            else:
                diff = _differences(to_jsonable(old.get("identity")), self.identity)
                shown = ", ".join(diff[:6]) + (f" and {len(diff) - 6} more" if len(diff) > 6 else "")
                detail = f"the output of {what} with other inputs (differs in: {shown})"
            raise RunFolderError(
                f"{self.path} holds {detail}: choose another --out, or pass --overwrite to replace "
                "it" + ("; --resume continues only the same run" if self.resume else "")
            )
        if not self.resume:
            done = len(old.get("units", []))
            state = (
                "this finished run"
                if old.get("complete")
                else f"an unfinished run of this command ({done} unit(s) done)"
            )
            raise RunFolderError(
                f"{self.path} already holds {state}: pass --resume to "
                + ("reuse it" if old.get("complete") else "continue it")
                + ", --overwrite to start again, or choose another --out"
            )
        self._manifest = old
        self._manifest["complete"] = False
        self._write()

    def _clear(self, old: Mapping[str, Any]) -> None:
        """Delete every file an older run listed (and its units): nothing stale stays."""
        for name in old.get("files", []):
            target = self.path / name
            if target.is_file() and self.path.resolve() in target.resolve().parents:
                target.unlink()
                self.replaced.append(name)
        units = self.path / UNITS
        if units.is_dir():
            shutil.rmtree(units)
        (self.path / MANIFEST).unlink(missing_ok=True)
        for folder in sorted({(self.path / n).parent for n in old.get("files", [])}, key=lambda p: -len(p.parts)):
            if folder != self.path and folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()

    def _write(self) -> None:
        write_json(self.path / MANIFEST, self._manifest)

    def _check_open(self) -> None:
        if not self._entered:
            raise LstmacError("a RunFolder is used inside its `with` block only")

    # ------------------------------------------------------------- units
    @staticmethod
    def _unit_file(name: str) -> str:
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in name.replace("/", "__"))
        return f"{UNITS}/{safe}.json"

    @property
    def units(self) -> list[str]:
        """The finished units, in the order they finished."""
        return list(self._manifest.get("units", []))

    def unit(self, name: str) -> Any | None:
        """A finished unit's saved data, or None (not finished, or its file is unreadable: redone)."""
        self._check_open()
        if name not in self._manifest.get("units", []):
            return None
        try:
            return read_json(self.path / self._unit_file(name))["data"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def save_unit(self, name: str, data: Any) -> None:
        """Save a finished unit atomically, then list it in the manifest (the commit)."""
        self._check_open()
        write_json(self.path / self._unit_file(name), {"unit": name, "data": data})
        units = [u for u in self._manifest.get("units", []) if u != name]
        self._manifest["units"] = [*units, name]
        self._write()
        if self._watchdog is not None:
            self._watchdog.beat(f"unit {name} done ({len(self._manifest['units'])} in all)")
        fault_point("unit-saved")

    # ------------------------------------------------------------- files
    def finish(self, files: Iterable[str | os.PathLike]) -> None:
        """Record the files the run wrote (paths relative to the folder, or inside it) and mark it
        complete.  Files a previous completion listed and this one does not are deleted."""
        self._check_open()
        names = sorted({self._relative(f) for f in files} | {MANIFEST})
        for stale in set(self._manifest.get("files", [])) - set(names):
            (self.path / stale).unlink(missing_ok=True)
        self._manifest["files"] = names
        self._manifest["complete"] = True
        self._write()

    def _relative(self, f: str | os.PathLike) -> str:
        """A written file's name inside the folder: ``out / name``, an absolute path, or a bare name."""
        p = Path(f)
        base = self.path.parts
        if not p.is_absolute() and p.parts[: len(base)] != base:
            p = self.path / p
        try:
            return p.resolve().relative_to(self.path.resolve()).as_posix()
        except ValueError:
            raise LstmacError(f"{f} is not inside the run folder {self.path}") from None

    @property
    def complete(self) -> bool:
        return bool(self._manifest.get("complete"))
