"""The loop as a value: :class:`RolloutFn` (a pure, jittable, differentiable function of the runs that
returns a :class:`Trajectory` of named signals) and :func:`execute`, which runs it with its batch spread
over the devices.  :class:`~lstmac.core.simulator.Simulator` builds them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import Array, batch_devices, jax, jnp, replicate, shard_batch, task_device
from lstmac._threads import run_concurrently
from lstmac.core.component import Component
from lstmac.core.loop import (  # noqa: F401
    SAMPLINGS,
    ClosedLoop,
    Runs,
    active_f,
    loop_signal_shape,
    scan_loop,
    signal_layout,
    signal_roles,
    unpack_signals,
)
from lstmac.core.solvers import Solver

PyTree = Any


class Trajectory(eqx.Module):
    """What a rollout function returns: named signals, running extremes and the divergence step.

    Every array has a leading run axis in a batch.  ``traj["e"]`` is one signal (sampled at
    ``t_k = k dt``, ``(N + 1, ...)`` per run); ``traj.signals`` is all of them by name;
    :meth:`to_numpy` copies them to the host at once.  (The steps are stored packed, one
    row per step, which is what makes the scan cheap; the names are the interface.)

    Attributes:
        extrema: ``<name>_min`` and ``<name>_max`` of the signals asked for in ``extrema``.
        diverged_step: the first step whose new state was non-finite, or -1.
    """

    rows: Array | None
    extrema: dict[str, Array]
    diverged_step: Array
    layout: tuple[tuple[str, tuple[int, ...]], ...] = eqx.field(static=True)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.layout)

    def __getitem__(self, name: str) -> Array:
        col = 0
        for nm, shape in self.layout:
            width = math.prod(shape) if shape else 1
            if nm == name:
                return unpack_signals(self.rows[..., col : col + width], ((nm, shape),))[nm]
            col += width
        raise KeyError(f"signal {name!r} was not recorded; recorded: {', '.join(self.names)}")

    @property
    def signals(self) -> dict[str, Array]:
        return {} if self.rows is None else unpack_signals(self.rows, self.layout)

    def to_numpy(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """``(signals, extrema)`` as NumPy arrays (one copy of the packed steps, then views)."""
        signals = {} if self.rows is None else unpack_signals(np.asarray(self.rows), self.layout)
        return signals, {k: np.asarray(v) for k, v in self.extrema.items()}


class RolloutFn(eqx.Module):
    """The closed loop as a pure, jittable and differentiable function (:meth:`Simulator.rollout_fn`).

    ``fn(runs, components=None) -> Trajectory``.  ``components`` replaces the simulator's
    components by others of the same kinds (for example the LSTM with new weights, inside
    a training step); gradients flow to every array in them and in ``runs``.  A batch
    (``fn.batched``) is vectorised with ``vmap`` when every run shares one schedule, and
    runs one after the other (``lax.map``, so that each schedule switch stays a real
    conditional) otherwise.  :func:`execute` spreads a batch over the devices.
    """

    loop: ClosedLoop
    solver: Solver
    n_steps: int = eqx.field(static=True)
    dt: float = eqx.field(static=True)
    record: tuple[str, ...] | None = eqx.field(static=True)
    extrema: tuple[str, ...] = eqx.field(static=True)
    layout: tuple[tuple[str, tuple[int, ...]], ...] = eqx.field(static=True)
    mode: str = eqx.field(static=True)  # "single", "vmap" or "map"
    axes: Any = eqx.field(static=True)  # a Runs of 0 / None per field (vmap mode)
    gradients: tuple = eqx.field(static=True, default=())  # gradient policies (lstmac.core.gradients)
    sampling: str = eqx.field(static=True, default="stage")  # "stage" or "step" (Simulator's sampling)

    @property
    def batched(self) -> bool:
        return self.mode != "single"

    def with_components(self, components: Sequence[Component]) -> RolloutFn:
        """The same function with other components of the same kinds and signals."""
        comps = tuple(components)
        old = self.loop.components
        if len(comps) != len(old) or any(type(a) is not type(b) or a.signals != b.signals for a, b in zip(comps, old)):
            raise ConfigError(
                "a rollout function's components can only be replaced by components of the same kinds, "
                f"got {[type(c).__name__ for c in comps]} for {[type(c).__name__ for c in old]}"
            )
        return eqx.tree_at(lambda f: f.loop.components, self, comps)

    def __call__(self, runs: Runs, components: Sequence[Component] | None = None) -> Trajectory:
        fn = self if components is None else self.with_components(components)
        loop = fn.loop

        def one(r: Runs, batched: bool) -> tuple:
            return scan_loop(
                loop,
                r,
                self.n_steps,
                self.dt,
                self.solver,
                self.record,
                self.extrema,
                batched,
                self.gradients,
                self.sampling,
            )

        if self.mode == "single":
            rows, ext, bad = one(runs, False)
        elif self.mode == "vmap":
            rows, ext, bad = jax.vmap(lambda r: one(r, True), in_axes=(self.axes,))(runs)
        else:
            rows, ext, bad = jax.lax.map(lambda r: one(r, False), runs)
        return Trajectory(rows, ext, bad, self.layout)


@eqx.filter_jit
def _call(fn: RolloutFn, runs: Runs, components: tuple | None) -> Trajectory:
    return fn(runs, components)


def full_batch(runs: Runs, axes: Runs, size: int) -> Runs:
    """Broadcast the shared (axis None) fields of a batch to a leading run axis."""

    def expand(ax: Any, sub: Any) -> Any:
        if ax == 0:
            return sub
        return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (size,) + jnp.shape(x)), sub)

    return jax.tree.map(expand, axes, runs, is_leaf=lambda a: a is None or isinstance(a, int))


def _take(runs: Runs, axes: Any, idx: np.ndarray) -> Runs:
    """The runs ``idx`` of a batch (fields without a run axis are shared)."""

    def pick(ax: Any, sub: Any) -> Any:
        return sub if ax is None else jax.tree.map(lambda a: a[idx], sub)

    return jax.tree.map(pick, axes, runs, is_leaf=lambda a: a is None or isinstance(a, int))


#: the linear-algebra primitives that XLA:CPU runs as LAPACK kernels, whose batched form splits its batch
#: over the intra-op thread pool and waits for it (jaxlib's ``ParallelBatchMap``)
LINALG_PRIMITIVES = frozenset(
    {
        "eigh",
        "svd",
        "qr",
        "geqrf",
        "geqp3",
        "householder_product",
        "lu",
        "cholesky",
        "triangular_solve",
        "eig",
        "schur",
        "hessenberg",
        "tridiagonal",
        "tridiagonal_solve",
    }
)
_LINALG: dict[Any, bool] = {}


def _subjaxprs(value: Any) -> list[Any]:
    if hasattr(value, "eqns"):
        return [value]
    if hasattr(value, "jaxpr") and hasattr(value.jaxpr, "eqns"):
        return [value.jaxpr]
    if isinstance(value, (list, tuple)):
        return [j for v in value for j in _subjaxprs(v)]
    return []


def _uses_linalg(jaxpr: Any) -> bool:
    for eqn in jaxpr.eqns:
        if eqn.primitive.name in LINALG_PRIMITIVES:
            return True
        if any(_uses_linalg(sub) for v in eqn.params.values() for sub in _subjaxprs(v)):
            return True
    return False


def batched_linalg(fn: RolloutFn, runs: Runs, components: tuple | None) -> bool:
    """Whether the loop calls a LAPACK kernel (``eigh``, ``svd``, ...; CL-MRAC's SVD stack selection):
    traced once per loop structure.

    A batch of such a loop must not be split over several CPU devices.  jaxlib's batched LAPACK kernels
    split their batch over XLA:CPU's intra-op thread pool and block their own worker thread until the
    parts are done (``jax::ParallelBatchMap``, a ``BlockingCounter``); with the batch split over two devices
    on two cores, both pool threads block in such a wait at once and the parts they scheduled never get a
    thread: a deadlock with every thread idle (measured: 200 runs of CL-MRAC's SVD stack never return;
    the native stacks show both ``tf_XLAEigen`` threads in ``ParallelBatchMap``).  On one device one
    thread waits and the others do the work."""
    key = (jax.tree_util.tree_structure(fn), jax.tree_util.tree_structure(components))
    if key not in _LINALG:
        closed = eqx.filter_make_jaxpr(lambda r, c: fn(r, c))(runs, components)[0]
        _LINALG[key] = _uses_linalg(closed.jaxpr)
    return _LINALG[key]


def execute(
    fn: RolloutFn, runs: Runs, components: Sequence[Component] | None = None, *, device: Any = None
) -> Trajectory:
    """Run a rollout function (jitted), spreading a batch over the devices.

    The one batching strategy of lstmac: a single run runs as it is; a batch with one
    shared schedule is split along its run axis over the devices and vectorised
    (``vmap``); a batch of different schedules is cut into one chunk per device, the
    chunks run concurrently, one thread per device, all on the one task device
    (:func:`lstmac._jax.task_device`: so the loop compiles once), each a ``lax.map``, and are
    joined in order.  Training, normalisation, evaluation and ``bench`` all go through here or
    through ``fn`` itself.  Each run's numbers do not depend on how the batch is cut.

    Arguments:
        fn: from :meth:`Simulator.rollout_fn`.
        runs: its inputs (batched when ``fn.batched``).
        components: replacement components (see :class:`RolloutFn`).
        device: run the whole batch on this one device, in the calling thread (training
            runs one seed's validation in its worker thread this way, while the other workers
            train).

    Returns:
        The :class:`Trajectory` (not yet copied to the host).
    """
    comps = None if components is None else tuple(components)
    if device is not None:
        return _call(fn, jax.device_put(runs, device), None if comps is None else jax.device_put(comps, device))
    if fn.mode == "single":
        return _call(fn, runs, comps)
    size = int(jnp.shape(runs.scale)[0])
    devices = batch_devices()
    if fn.mode == "vmap":
        if len(devices) > 1 and batched_linalg(fn, runs, comps):  # one device: see batched_linalg
            return _call(fn, runs, comps)
        placed, padded = shard_batch(runs, fn.axes, size)
        # components placed on one device (a training's network) go to every device of the batch
        traj = _call(fn, placed, replicate(comps, size))
        return traj if padded == size else jax.tree.map(lambda a: a[:size], traj)
    n_chunks = max(1, min(len(devices), size))
    per = -(-size // n_chunks)
    # every chunk on the one task device, each from its own thread: calls made one after the other
    # from one thread would run one after the other, and one device compiles the loop once
    dev = task_device()
    comps_d = None if comps is None else jax.device_put(comps, dev)

    def chunk(c: int) -> Any:
        idx = np.minimum(np.arange(c * per, (c + 1) * per), size - 1)  # pad the last chunk by repeating a run
        runs_c = jax.device_put(_take(runs, fn.axes, idx), dev)
        return lambda: jax.block_until_ready(_call(fn, runs_c, comps_d))

    outs = run_concurrently([chunk(c) for c in range(n_chunks)])
    joined = jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)
    return jax.tree.map(lambda a: a[:size], joined)
