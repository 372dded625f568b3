"""Concurrent tasks, one Python thread per batch device (kept apart from :mod:`lstmac._jax`, so that
the modules that only describe things, the config schema among them, never start threads)."""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from lstmac._jax import batch_devices

__all__ = ["run_concurrently"]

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
