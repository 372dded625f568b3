"""JAX set-up shared by every module: float64 everywhere, and one CPU device per core.

Before JAX is first imported, lstmac asks XLA for one host (CPU) device per core
(``--xla_force_host_platform_device_count``), so that batches of rollouts are
split across the cores (see :func:`shard_batch`); a single rollout runs on one
device as usual.  This is skipped when JAX was imported before lstmac, when
``XLA_FLAGS`` already sets the count, or when ``LSTMAC_CPU_DEVICES=1``.
"""

from __future__ import annotations

import os
import sys


def _request_cpu_devices() -> None:
    if "jax" in sys.modules:
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" in flags:
        return
    wanted = os.environ.get("LSTMAC_CPU_DEVICES")
    count = int(wanted) if wanted else min(os.cpu_count() or 1, 8)
    if count > 1:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={count}".strip()


_request_cpu_devices()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

Array = jax.Array
FLOAT = jnp.float64


def batch_devices() -> list:
    """The devices a batch is split across: all CPU devices when computing on the CPU, else one."""
    devices = jax.devices()
    if devices[0].platform != "cpu":
        return devices[:1]
    return devices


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
    from jax.sharding import Mesh, NamedSharding, PartitionSpec  # noqa: PLC0415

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


__all__ = ["Array", "FLOAT", "batch_devices", "jax", "jnp", "shard_batch"]
