"""JAX set-up shared by every module: float64 everywhere.

Importing lstmac turns on ``jax_enable_x64`` (the whole library computes in float64):
that is the only process-wide state it changes.  Splitting batches over one CPU device
per core is the caller's choice: the command line calls :func:`configure_cpu_devices`
before any computation (so do the test suite and the benchmarks); a library user may
call it too, before JAX first touches a device.
"""

from __future__ import annotations

import os
from typing import Any

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402  (after float64 is on)
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: E402

Array = jax.Array
FLOAT = jnp.float64


def configure_cpu_devices(count: int | None = None) -> int:
    """Ask XLA for ``count`` host (CPU) devices (default: one per core, at most 8, or
    ``LSTMAC_CPU_DEVICES``), so that batches of rollouts and the training seeds are spread
    over the cores.  It must run before JAX first uses a device; later it changes nothing.

    Returns:
        The number of CPU devices in effect.
    """
    wanted = os.environ.get("LSTMAC_CPU_DEVICES")
    if count is None:
        count = int(wanted) if wanted else min(os.cpu_count() or 1, 8)
    try:
        jax.config.update("jax_num_cpu_devices", max(1, int(count)))
    except RuntimeError:  # the backend is already up: keep what it has
        pass
    return len(jax.devices("cpu"))


def compilation_cache_dir(out: str | os.PathLike) -> str | None:
    """Where a run folder's work keeps its compiled loops: ``LSTMAC_COMPILATION_CACHE`` (one cache shared
    by every run and campaign that names it), else ``out/jax-cache``; None with
    ``LSTMAC_NO_COMPILATION_CACHE`` set."""
    if os.environ.get("LSTMAC_NO_COMPILATION_CACHE"):
        return None
    return os.environ.get("LSTMAC_COMPILATION_CACHE") or os.path.join(os.fspath(out), "jax-cache")


def enable_compilation_cache(path: str | os.PathLike) -> None:
    """Keep XLA's compiled loops in ``path`` (JAX's persistent compilation cache), so that another
    process compiling the same loop reads it instead (a sweep's cells, on every worker of a shared
    file system).  The numbers do not change (the same executable); the first call of a process
    wins, and it must come before the process's first compilation to cover it.

    Measured on 2 cores: a 6-episode training with a warm cache 13.4 s, against 32.3 s without.
    """
    if jax.config.jax_compilation_cache_dir:
        return
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)


#: JAX's compile events and the name :func:`compile_clock` gives each
_CLOCK_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
    "/jax/core/compile/backend_compile_duration": "compile",
    "/jax/compilation_cache/compile_time_saved_sec": "saved",
}
_clock: dict[str, float] = {}


def _on_duration(event: str, duration: float, **_kw: Any) -> None:
    name = _CLOCK_EVENTS.get(event)
    if name is not None:
        _clock[name] = _clock.get(name, 0.0) + duration


def _on_event(event: str, **_kw: Any) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _clock["cache_hits"] = _clock.get("cache_hits", 0.0) + 1


def compile_clock() -> dict[str, float]:
    """This process's compile time so far, in seconds: ``trace`` (Python to jaxpr; a trace nested in
    another is counted in both), ``lower`` (jaxpr to MLIR), ``compile`` (XLA, or reading the persistent
    cache), ``saved`` (the compile time that the persistent cache's hits saved) and ``cache_hits``.
    The first call starts the clock; take the difference of two calls to time a piece of work."""
    if not _clock:
        from jax import monitoring

        _clock.update({name: 0.0 for name in (*_CLOCK_EVENTS.values(), "cache_hits")})
        monitoring.register_event_duration_secs_listener(_on_duration)
        monitoring.register_event_listener(_on_event)
    return dict(_clock)


def batch_devices() -> list:
    """The devices a batch is split across: all CPU devices when computing on the CPU, else one.
    Their number is also the number of threads that run tasks concurrently (:func:`lstmac._threads.run_concurrently`)."""
    devices = jax.devices()
    if devices[0].platform != "cpu":
        return devices[:1]
    return devices


def task_device() -> Any:
    """The one device that the concurrent tasks of :func:`lstmac._threads.run_concurrently` compute on.

    XLA:CPU runs a computation on the thread that dispatches it, whichever CPU device it is
    for, so the threads give the parallelism, not the devices (measured: two training episodes
    from two threads take 0.241 s on one device and 0.242 s on two, with the same numbers).
    A function called on two devices is compiled twice, and two compilations side by side take
    as long as one after the other (measured: 1.10 s against 1.11 s; a compilation already uses
    more than one core), so every task computes on the first device: each function compiles once.
    """
    return batch_devices()[0]


def shard_batch(tree, axes, size: int):
    """Pad a batched pytree to a multiple of the device count and split it on its leading axis.

    Arguments:
        tree: the inputs; leaves whose axis in ``axes`` is 0 carry the batch.
        axes: a pytree prefix of ``tree`` with 0 (batched) or None (shared).
        size: the batch size.

    Returns:
        ``(tree, padded_size)``; the padded runs repeat the last run and must be dropped.
    """
    devices = batch_devices()
    n_dev = len(devices)
    if n_dev == 1 or size < n_dev:
        return tree, size
    padded = -(-size // n_dev) * n_dev
    mesh = Mesh(np.array(devices), ("batch",))
    split = NamedSharding(mesh, PartitionSpec("batch"))
    replicated = NamedSharding(mesh, PartitionSpec())

    def place(ax, sub):
        def leaf(x):
            x = jnp.asarray(x)
            if ax == 0:
                if padded > size:
                    pad = jnp.repeat(x[-1:], padded - size, axis=0)
                    x = jnp.concatenate([x, pad], axis=0)
                return jax.device_put(x, split)
            return jax.device_put(x, replicated)

        return jax.tree.map(leaf, sub)

    placed = jax.tree.map(place, axes, tree, is_leaf=lambda a: a is None or isinstance(a, int))
    return placed, padded


def replicate(tree, size: int):
    """Put a pytree (the components a sharded batch runs with) on every device that
    :func:`shard_batch` splits a batch of ``size`` over; unchanged where it splits nothing."""
    devices = batch_devices()
    if len(devices) == 1 or size < len(devices) or tree is None:
        return tree
    replicated = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec())
    return jax.tree.map(lambda x: jax.device_put(x, replicated) if isinstance(x, (jax.Array, np.ndarray)) else x, tree)


__all__ = [
    "Array",
    "FLOAT",
    "batch_devices",
    "configure_cpu_devices",
    "enable_compilation_cache",
    "jax",
    "jnp",
    "replicate",
    "shard_batch",
    "task_device",
]
