"""Concurrent tasks, one Python thread per batch device (kept apart from :mod:`lstmac._jax`, so that
the modules that only describe things, the config schema among them, never start threads)."""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from lstmac._jax import batch_devices

__all__ = ["run_concurrently", "Watchdog", "stall_seconds"]

_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def run_concurrently(tasks: Sequence[Callable[[], Any]]) -> list[Any]:
    """Run ``tasks`` concurrently, one Python thread per batch device, and return their results in order.

    A computation dispatched to a CPU device runs on the calling thread: calls to two
    devices made one after the other from one thread run one after the other (measured:
    two chunks of validation runs took 0.30 s from one thread, 0.15 s from two).  JAX
    releases the GIL while it computes, so one thread per device keeps every core busy.
    Each task should end with ``jax.block_until_ready``.  The pool is shared by the whole
    process; a task must not wait on another task of the pool.
    """
    global _POOL
    tasks = list(tasks)
    workers = len(batch_devices())
    if len(tasks) <= 1 or workers <= 1:
        return [task() for task in tasks]
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(workers, thread_name_prefix="lstmac-device")
    return [f.result() for f in [_POOL.submit(task) for task in tasks]]


def stall_seconds() -> float:
    """Seconds without progress after which a long job reports where it stands (``LSTMAC_STALL_SECONDS``,
    default 1800)."""
    try:
        return max(0.01, float(os.environ.get("LSTMAC_STALL_SECONDS") or 1800.0))
    except ValueError:
        return 1800.0


class Watchdog:
    """Reports a long job that makes no progress, instead of waiting in silence.

    Used as a context manager around a long job (a training, a run folder's units); the job calls
    :meth:`beat` as it progresses (an episode, a finished unit).  When no beat has come for ``seconds``
    (:func:`stall_seconds`), a daemon thread prints one line to stderr naming the job and where it was last,
    and again after each further ``seconds`` of silence.  It never stops the job.

    Arguments:
        what: the job, as the line names it (``training runs/x``).
        seconds: the silence that is reported (default :func:`stall_seconds`).
    """

    def __init__(self, what: str, seconds: float | None = None) -> None:
        self.what = what
        self.seconds = stall_seconds() if seconds is None else float(seconds)
        self.where = "its start"
        self._last = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.reports = 0

    def beat(self, where: str) -> None:
        """The job has progressed (to ``where``)."""
        self.where = where
        self._last = time.monotonic()

    def _watch(self) -> None:
        while not self._stop.wait(min(self.seconds, 30.0)):
            idle = time.monotonic() - self._last
            if idle >= self.seconds:
                self.reports += 1
                print(
                    f"lstmac: {self.what} has made no progress for {idle:.0f} s; it was last at {self.where}",
                    file=sys.stderr,
                    flush=True,
                )
                self._last = time.monotonic()

    def __enter__(self) -> Watchdog:
        self._last = time.monotonic()
        self._thread = threading.Thread(target=self._watch, name="lstmac-watchdog", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
