"""The closed-loop simulator: one jitted ``lax.scan`` over fixed steps, batched with ``vmap``.

Closed loop (docs/method.md section 1):

    x' = A x + B_m r + B (u + f),    x_m' = A_m x_m + B_m r,    e = x - x_m
    u_cmd = u_bl + (sum of every CONTROL signal of the components),   u_bl = -K x   (eq 13)
    f_hat = (sum of every ESTIMATE signal)

and the actuator maps the commanded u to the applied u.

The public entry points: :meth:`Simulator.rollout_fn` gives the loop as a pure, jittable,
differentiable function returning a :class:`Trajectory` of named signals;
:func:`execute` runs it, spreading batches over the devices; :meth:`Simulator.rollout`
and :meth:`Simulator.run` wrap both for NumPy arrays and result objects.

Each step ``[t_k, t_k + dt]``:

1. every component's discrete state is sampled (e.g. the LSTM, every T seconds);
2. the active uncertainty segment is chosen once, at the step midpoint (so a
   switch on the time grid acts exactly at that grid point; piecewise-constant
   commands are resolved the same way), and a ``lax.switch``
   runs the solver step with that segment's function (one conditional per step,
   which keeps a single ANN rollout at about 2 us per step on a 2-core CPU);
3. stage 1 of the solver is evaluated first: it fixes the applied input and the
   saturation flags and gives every recorded signal at ``t_k``;
4. the solver advances x, x_m and the components' continuous states together;
5. a non-finite state marks the step, and the run raises
   :class:`~lstmac.SimulationDiverged` naming the time and the segment.

The recorded trajectory has ``N + 1`` samples ``t_k = k dt``, ``k = 0..N``,
``N = duration / dt``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, NamedTuple

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError, LstmacError, SimulationDiverged
from lstmac._jax import Array, jax, jnp
from lstmac.core.actuator import Actuator, IdealActuator
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.budget import check_bytes, check_seed, check_steps, gib, memory_budget
from lstmac.core.component import Component, LoopModel
from lstmac.core.gradients import GradientPolicy, check_policies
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
from lstmac.core.planner import Planner
from lstmac.core.reference import Reference, Step
from lstmac.core.result import BatchResult, SimulationResult
from lstmac.core.rollout import (  # noqa: F401
    PyTree,
    RolloutFn,
    Trajectory,
    execute,
    full_batch,
)
from lstmac.core.sensors import NOISE_KEY, Sensors
from lstmac.core.signals import LOOP_SIGNALS, Role
from lstmac.core.solvers import RK4, Solver
from lstmac.core.uncertainty import Uncertainty

__all__ = [
    "ClosedLoop",
    "Simulator",
    "SIGNALS",
    "LOOP_SIGNALS",
    "Runs",
    "RolloutFn",
    "Trajectory",
    "execute",
    "steps_for",
]


SIGNALS = LOOP_SIGNALS


def _component_states(components: tuple, key: Array) -> tuple:
    """Every component's initial states; component i draws from ``fold_in(key, i)``."""
    return tuple(comp.init(jax.random.fold_in(key, i)) for i, comp in enumerate(components))


#: one compiled call instead of eager dispatches
_init_states = eqx.filter_jit(_component_states)


@eqx.filter_jit
def _init_states_batch(components: tuple, keys: Array) -> tuple:
    return jax.vmap(lambda k: _init_states(components, k))(keys)


@jax.jit
def _noise_keys(keys: Array) -> Array:
    """The sensor-noise key of each run key (``fold_in(key, NOISE_KEY)``)."""
    return jax.vmap(lambda k: jax.random.fold_in(k, NOISE_KEY))(keys)


@jax.jit
def _keys(seeds: Array) -> Array:
    """``PRNGKey(seed)`` for each seed, in one compiled call."""
    return jax.vmap(jax.random.PRNGKey)(seeds)


def steps_for(duration: float, dt: float) -> int:
    """Number of steps N = duration / dt (must be a whole number)."""
    for name, value in (("dt", dt), ("duration", duration)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
            raise ConfigError(f"{name} must be a number of seconds, got {value!r}")
    if not (dt > 0 and math.isfinite(dt)):
        raise ConfigError(f"dt must be a positive number, got {dt}")
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"duration must be a positive number, got {duration}")
    n = round(duration / dt)
    if abs(n * dt - duration) > 1e-9 * max(1.0, duration):
        raise ConfigError(f"duration {duration} s is not a whole number of steps of dt = {dt} s")
    return int(n)


def _vector(name: str, value: Any, size: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).reshape(size)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be {size} numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite, got {arr.tolist()}")
    return arr


class _Schedule(NamedTuple):
    starts: np.ndarray
    fn_ids: np.ndarray
    gains: np.ndarray


class Simulator:
    """Runs the closed loop for one design, set of components, actuator and command.

    Arguments:
        design: the baseline design (:class:`~lstmac.ClosedLoopDesign`).
        components: controller components, e.g. ``[AdaptiveNN(design)]``; none for the baseline alone.
        actuator: an actuator model (default :class:`~lstmac.IdealActuator`), with its lag.
        sensors: measurement noise and transport delay (:class:`~lstmac.Sensors`; default
            none: perfect, instantaneous measurement).
        reference: the command (default: 0.1 step at t = 1 s on every output).
        dt: fixed step (default 0.01 s).
        solver: :class:`~lstmac.RK4` (default) or :class:`~lstmac.Euler`.
        sampling: when the controllers compute their command. ``"stage"`` (default): at every solver
            stage, from the state inside the step (a continuous-time idealisation: such a law can react
            before the next sample); ``"step"``: once per step, from the sample at ``t_k``, the command
            and the components' state derivatives then held over the step (a digital flight computer:
            the default of the ``real`` setting).  The actuator ramps inside the step in both.

    Example:
        >>> design = ClosedLoopDesign.from_plant("b747")
        >>> sim = Simulator(design, [AdaptiveNN(design)])
        >>> res = sim.run(get_uncertainty("paper-test"), duration=60.0, seed=0)
    """

    def __init__(
        self,
        design: ClosedLoopDesign,
        components: Sequence[Component | Planner] = (),
        *,
        actuator: Actuator | None = None,
        reference: Reference | None = None,
        dt: float = 0.01,
        solver: Solver | None = None,
        sensors: Sensors | None = None,
        sampling: str = "stage",
    ) -> None:
        if sampling not in SAMPLINGS:
            raise ConfigError(f"sampling must be one of {', '.join(map(repr, SAMPLINGS))}, got {sampling!r}")
        if not isinstance(design, ClosedLoopDesign):
            raise ConfigError(
                f"Simulator needs a ClosedLoopDesign (ClosedLoopDesign.from_plant(...)), got {type(design).__name__}"
            )
        for name, value, kind in (
            ("actuator", actuator, Actuator),
            ("reference", reference, Reference),
            ("solver", solver, Solver),
            ("sensors", sensors, Sensors),
        ):
            if value is not None and not isinstance(value, kind):
                raise ConfigError(f"{name} must be a {kind.__name__}, got {type(value).__name__}")
        if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating, np.integer)):
            raise ConfigError(f"dt must be a number of seconds, got {dt!r}")
        if (
            components is None
            or isinstance(components, (Component, Planner, str, bytes))
            or not isinstance(components, Iterable)
        ):
            raise ConfigError(
                "components must be a list of lstmac Components (an empty list for the baseline "
                f"alone), got {components!r:.80}"
            )
        self.design = design
        self.components = tuple(components)
        self.actuator = actuator if actuator is not None else IdealActuator()
        self.reference = reference if reference is not None else Step(0.1, 1.0, s=design.plant.s)
        self.dt = float(dt)
        self.solver = solver if solver is not None else RK4()
        self.sensors = sensors
        self.sampling = str(sampling)
        lag = float(self.actuator.lag)
        if 0 < lag < self.dt / 2:
            raise ConfigError(
                f"the actuator lag {lag:g} s is shorter than half the step ({self.dt:g} s): the "
                "explicit solver cannot integrate it; use a smaller dt or lag = 0"
            )
        if sensors is not None:
            sensors.check(design.plant.n_p)
            sensors.delay_steps(self.dt)
        model = LoopModel(design, self.actuator, self.reference, self.solver, sensors, self.dt, self.sampling)
        #: the loop the components run in (what a planner plans in)
        self.model = model
        #: the planners (``clairvoyant``) by the place of their player in :attr:`components`
        self.planners: dict[int, Planner] = {j: p for j, p in enumerate(self.components) if isinstance(p, Planner)}
        self.components = tuple(p.player() if isinstance(p, Planner) else p for p in self.components)
        self.components = tuple(comp.attach(model) if isinstance(comp, Component) else comp for comp in self.components)
        #: what the planners reported in the last rollout_fn, one entry per planner and run
        self.plan_reports: list[Any] = []
        self._loops: dict[tuple, ClosedLoop] = {}
        self._probed: set[Any] = set()
        steps_for(self.dt, self.dt)
        if self.reference.amplitude.shape != (design.plant.s,):
            raise ConfigError(
                f"the command has {self.reference.amplitude.shape[0]} outputs, the plant has {design.plant.s}"
            )
        lates = sorted({comp.late_truth for comp in self.components if isinstance(comp, Component) and comp.late_truth})
        if len(lates) > 1:
            raise ConfigError(
                f"the components are told of the switches {' and '.join(map(str, lates))} samples late: "
                "one loop carries one delay of the truth (give them the same late)"
            )
        names: dict[str, str] = {name: "the loop" for name in LOOP_SIGNALS}
        for comp in self.components:
            if not isinstance(comp, Component):
                raise ConfigError(f"components must be lstmac Components, got {type(comp).__name__}")
            comp.check(design)
            built_for = comp.sample_time()
            if built_for is not None and abs(float(built_for) - self.dt) > 1e-12 * max(1.0, self.dt):
                raise ConfigError(
                    f"{type(comp).__name__} was built for dt = {float(built_for):g} s, and this "
                    f"simulator steps dt = {self.dt:g} s: build it with dt={self.dt:g}"
                )
            for sig in comp.signals:
                if sig in names:
                    raise ConfigError(f"{names[sig]} and {type(comp).__name__} both emit {sig!r}")
                names[sig] = type(comp).__name__

    # ----------------------------------------------------------------- pieces
    def signal_roles(self) -> dict[str, Role]:
        """The components' signals with their roles (:class:`~lstmac.Role`)."""
        return signal_roles(self.components)

    def _loop(self, table: tuple[Any, ...], has_linear: bool = False) -> ClosedLoop:
        cached = self._loops.get((table, has_linear))
        if cached is not None:
            return cached
        d = self.design
        loop = ClosedLoop(
            A=jnp.asarray(d.A),
            B=jnp.asarray(d.B),
            B_m=jnp.asarray(d.B_m),
            A_m=jnp.asarray(d.A_m),
            K=jnp.asarray(d.K),
            components=self.components,
            actuator=self.actuator,
            reference=self.reference,
            sensors=self.sensors,
            table=table,
            n_p=d.plant.n_p,
            m=d.plant.m,
            has_linear=has_linear,
        )
        self._loops[(table, has_linear)] = loop
        return loop

    def _check_uncertainty(self, unc: Uncertainty) -> None:
        if unc.m != self.design.plant.m:
            raise ConfigError(f"the uncertainty has {unc.m} output(s), the plant has {self.design.plant.m} input(s)")

    def init_states(self, key: Array) -> tuple:
        """Initial states of the components for one PRNG key.

        Component i draws from ``fold_in(key, i)``, so adding a component after the
        ANN (the LSTM) leaves the ANN's initial weights of a seed unchanged.
        """
        return _init_states(self.components, key)

    def _inputs(
        self,
        uncertainties: Sequence[Uncertainty],
        keys: Sequence[Array],
        x_p0: np.ndarray | None,
        u0: np.ndarray | None,
    ) -> tuple[ClosedLoop, Runs, Runs]:
        """Loop and per-run inputs.  ``axes`` marks the batched fields (0) of a batch;
        the schedule fields are shared (None) when every run has the same schedule."""
        table: dict[Any, int] = {}
        schedules = []
        for unc in uncertainties:
            self._check_uncertainty(unc)
            for i, seg in enumerate(unc.segments):
                self._probe(unc, i, seg)
            ids = [table.setdefault(seg.fn, len(table)) for seg in unc.segments]
            schedules.append(_Schedule(unc.starts, np.asarray(ids), np.array([seg.gain for seg in unc.segments])))
        n_p, m = self.design.plant.n_p, self.design.plant.m
        width = max(len(sc.starts) for sc in schedules)

        def pad(a: np.ndarray, value: float) -> np.ndarray:
            return np.concatenate([a, np.full(width - len(a), value)])

        same = all(
            len(sc.starts) == len(schedules[0].starts)
            and np.array_equal(sc.starts, schedules[0].starts)
            and np.array_equal(sc.fn_ids, schedules[0].fn_ids)
            and np.array_equal(sc.gains, schedules[0].gains)
            for sc in schedules
        )
        lin = [np.zeros((m, n_p)) if u.linear is None else u.linear for u in uncertainties]
        for L in lin:
            if L.shape != (m, n_p):
                raise ConfigError(f"the uncertainty's K_u must have shape ({m}, {n_p}), got {L.shape}")
        x0 = np.zeros(n_p) if x_p0 is None else _vector("x_p0", x_p0, n_p)
        a0 = np.zeros(m) if u0 is None else _vector("u0", u0, m)
        batched = len(uncertainties) > 1
        noisy = self.sensors is not None and self.sensors.noisy
        sensor_keys = _noise_keys(jnp.asarray(np.stack([np.asarray(k) for k in keys]))) if noisy else None
        if not batched:
            sc = schedules[0]
            run = Runs(
                jnp.asarray(sc.starts),
                jnp.asarray(sc.fn_ids),
                jnp.asarray(sc.gains),
                jnp.asarray(uncertainties[0].scale),
                jnp.asarray(lin[0]),
                jnp.asarray(x0),
                jnp.asarray(a0),
                self.init_states(keys[0]),
                None if sensor_keys is None else sensor_keys[0],
            )
            axes = Runs(None, None, None, None, None, None, None, None, None)
        else:
            if same:
                sc = schedules[0]
                starts, ids, gains = jnp.asarray(sc.starts), jnp.asarray(sc.fn_ids), jnp.asarray(sc.gains)
            else:
                starts = jnp.asarray(np.stack([pad(sc.starts, np.inf) for sc in schedules]))
                ids = jnp.asarray(np.stack([pad(sc.fn_ids, 0) for sc in schedules]).astype(int))
                gains = jnp.asarray(np.stack([pad(sc.gains, 0.0) for sc in schedules]))
            run = Runs(
                starts,
                ids,
                gains,
                jnp.asarray([u.scale for u in uncertainties]),
                jnp.asarray(np.stack(lin)),
                jnp.asarray(x0),
                jnp.asarray(a0),
                _init_states_batch(self.components, jnp.asarray(np.stack([np.asarray(k) for k in keys]))),
                sensor_keys,
            )
            ax = None if same else 0
            axes = Runs(ax, ax, ax, 0, 0, None, None, 0, None if sensor_keys is None else 0)
        return self._loop(tuple(table), any(u.linear is not None for u in uncertainties)), run, axes

    def _probe(self, unc: Uncertainty, i: int, seg: Any) -> None:
        """Trace a segment function once (shapes only, nothing is computed): a function that raises,
        cannot be traced by JAX or returns the wrong shape is refused here, naming its segment,
        instead of failing as a JAX error inside the compiled loop."""
        try:
            if seg.fn in self._probed:
                return
        except TypeError:
            raise ConfigError(
                f"uncertainty '{unc.name}' {unc.describe_segment(i)}: its function must be hashable "
                f"(a plain function or an ExpressionFunction), got {type(seg.fn).__name__}"
            ) from None
        n_p, m = self.design.plant.n_p, self.design.plant.m
        where = f"uncertainty '{unc.name}' {unc.describe_segment(i)}"
        if not callable(seg.fn):
            raise ConfigError(f"{where}: its function is not callable ({type(seg.fn).__name__})")
        try:
            out = jax.eval_shape(
                seg.fn, jax.ShapeDtypeStruct((n_p,), jnp.float64), jax.ShapeDtypeStruct((), jnp.float64)
            )
        except LstmacError:
            raise
        except Exception as exc:  # noqa: BLE001 - a user's function: any error it raises is reported as its own
            raise ConfigError(
                f"{where}: its function f(x_p, t) cannot be traced by JAX with x_p of shape ({n_p},) "
                f"and a scalar t ({type(exc).__name__}: {' '.join(str(exc).split())[:300]}); it must "
                "be written with jax.numpy and return one value per input"
            ) from None
        leaves = jax.tree.leaves(out)
        if len(leaves) != 1 or math.prod(leaves[0].shape) != m or not jnp.issubdtype(leaves[0].dtype, jnp.number):
            got = (
                "a " + type(out).__name__ if len(leaves) != 1 else f"shape {tuple(leaves[0].shape)} ({leaves[0].dtype})"
            )
            raise ConfigError(
                f"{where}: its function returns {got}; it must return {m} number(s), one per plant "
                f"input (shape ({m},){' or ()' if m == 1 else ''})"
            )
        self._probed.add(seg.fn)

    def _state_bytes(self) -> int:
        """Bytes of one run's carried state: the components' (their shapes, traced without computing)
        and the transport delay's ring buffer."""
        shapes = jax.eval_shape(lambda k: _component_states(self.components, k), jax.random.PRNGKey(0))
        total = sum(math.prod(leaf.shape) * leaf.dtype.itemsize for leaf in jax.tree.leaves(shapes))
        if self.sensors is not None:
            n_p, m = self.design.plant.n_p, self.design.plant.m
            total += 8 * (self.sensors.measurement_delay(self.dt) * n_p + self.sensors.command_delay(self.dt) * m)
        return int(total)

    def _check_size(self, n_steps: int, n_runs: int, record: tuple[str, ...] | None) -> None:
        """Refuse a rollout whose record, state or loop count is too large, before anything is allocated:
        the record and the state against :func:`lstmac.core.budget.memory_budget`, the steps of every run and
        the components' inner loops against :func:`lstmac.core.budget.step_budget`."""
        loop = self._loop((), False)
        width = sum(math.prod(shape) if shape else 1 for _, shape in signal_layout(loop, record))
        need = 8 * (n_steps + 1) * width * n_runs
        budget = memory_budget()
        if need > budget:
            raise ConfigError(
                f"this rollout would record {n_runs} run(s) x {n_steps + 1} steps x {width} values = {gib(need)}, "
                f"more than the {gib(budget)} allowed (half of this machine's memory, or LSTMAC_MAX_BYTES): "
                "record fewer signals (record=...), shorten the duration, raise dt, or run fewer runs per batch"
            )
        if self.sensors is not None and self.sensors.delay_steps(self.dt) > n_steps:
            raise ConfigError(
                f"the transport delay of {self.sensors.delay:g} s is longer than the run "
                f"({n_steps * self.dt:g} s): nothing computed would reach the "
                f"{'controllers' if self.sensors.delay_on == 'measurement' else 'actuator'}"
            )
        extra_bytes = extra_iters = 0
        for comp in self.components:
            b, it = comp.footprint(n_steps)
            extra_bytes, extra_iters = extra_bytes + int(b), extra_iters + int(it)
        check_steps(
            n_runs * (n_steps + 1 + extra_iters),
            f"this rollout: {n_runs} run(s) x ({n_steps + 1} steps"
            + (f" + {extra_iters:.3g} inner iterations of the components" if extra_iters else "")
            + ")",
            hint="shorten the duration, raise dt, run fewer runs, or lower the components' inner loops",
        )
        per_run = self._state_bytes() + extra_bytes
        delay = (
            ""
            if self.sensors is None or not self.sensors.delay
            else (
                f", with the {self.sensors.delay:g} s transport delay's buffer of {self.sensors.delay_steps(self.dt)} steps"
            )
        )
        check_bytes(
            per_run * n_runs,
            f"the state of {n_runs} run(s) ({gib(per_run)} per run{delay})",
            hint="shorten the transport delay, shrink the components' buffers, or run fewer runs per batch",
        )

    def _check_names(self, names: Sequence[str]) -> None:
        known = (*LOOP_SIGNALS, *self.signal_roles())
        for name in names:
            if name not in known:
                raise ConfigError(f"unknown signal {name!r}; recorded signals: {', '.join(known)}")

    def _keys_for(self, n_runs: int, keys: Sequence[Array] | None, seeds: Sequence[int] | None) -> list[Array]:
        if keys is None:
            seeds = [0] if seeds is None else [check_seed(sd) for sd in seeds]
            keys = list(np.asarray(_keys(np.asarray(seeds, dtype=np.int64))))
        keys = list(keys)
        if len(keys) == 1 and n_runs > 1:
            keys = keys * n_runs
        return keys

    # ------------------------------------------------------------------- runs
    def rollout_fn(
        self,
        uncertainty: Uncertainty | Sequence[Uncertainty],
        *,
        duration: float,
        keys: Sequence[Array] | None = None,
        seeds: Sequence[int] | None = None,
        record: Sequence[str] | None = None,
        extrema: Sequence[str] = (),
        x_p0: np.ndarray | None = None,
        u0: np.ndarray | None = None,
        one_run: bool = False,
        gradients: Sequence[GradientPolicy] = (),
    ) -> tuple[RolloutFn, Runs]:
        """The closed loop as a pure function, and its inputs.

        Arguments:
            uncertainty: one schedule, or one per run of a batch.
            duration: seconds to simulate.
            keys / seeds: PRNG keys or integer seeds of the components' initial states,
                one per run (or one for all).
            record: the signals to keep per step (default: all; ``()`` for none).
            extrema: signals whose running min and max are returned.
            x_p0, u0: initial plant state and actuator position (default zero).
            one_run: ``fn`` runs one run of the batch: ``fn(runs.take(i))`` (the runs share the
                batch's function table, so one compiled loop serves every schedule of it: a
                training episode per schedule without a compilation per schedule).
            gradients: what ``jax.grad`` of ``fn`` sees (:mod:`lstmac.core.gradients`):
                ``Truncate(n)``, truncated backpropagation in windows of ``n`` steps;
                ``Detach(indices)``, components whose own state carries no gradient from one step to
                the next.  The values are the same (default: the gradient of the whole run).

        Returns:
            ``(fn, runs)``: ``fn(runs, components=None)`` is a :class:`RolloutFn` returning a
            :class:`Trajectory`; it can be jitted, vmapped and differentiated with ``jax.grad``.
        """
        uncs = [uncertainty] if isinstance(uncertainty, Uncertainty) else list(uncertainty)
        if not uncs:
            raise ConfigError("no uncertainty given")
        bad = [type(u).__name__ for u in uncs if not isinstance(u, Uncertainty)]
        if bad:
            raise ConfigError(f"uncertainties must be lstmac Uncertainty objects, got {', '.join(sorted(set(bad)))}")
        n_steps = steps_for(duration, self.dt)
        keys = self._keys_for(len(uncs), keys, seeds)
        if len(uncs) == 1 and len(keys) > 1:
            uncs = uncs * len(keys)
        if len(keys) != len(uncs):
            raise ConfigError(f"got {len(keys)} seeds for {len(uncs)} runs")
        rec_names = None if record is None else tuple(dict.fromkeys(record))
        self._check_names((*(rec_names or ()), *extrema))
        self._check_size(n_steps, len(uncs), rec_names)
        loop, runs, axes = self._inputs(uncs, keys, x_p0, u0)
        if self.planners:
            runs = self._planned(runs, uncs, keys, duration, x_p0, u0)
        mode = "single" if len(uncs) == 1 else ("vmap" if axes.starts is None else "map")
        if one_run:
            runs = (
                full_batch(runs, axes, len(uncs))
                if len(uncs) > 1
                else jax.tree.map(lambda a: jnp.asarray(a)[None], runs)
            )
            mode, axes = "single", Runs(*([None] * len(Runs._fields)))
        if mode == "map":  # lax.map takes every field per run
            runs = full_batch(runs, axes, len(uncs))
            axes = Runs(*([0] * len(Runs._fields)))
        policies = check_policies(gradients, len(self.components))
        fn = RolloutFn(
            loop,
            self.solver,
            n_steps,
            self.dt,
            rec_names,
            tuple(extrema),
            signal_layout(loop, rec_names),
            mode,
            axes,
            policies,
            self.sampling,
        )
        return fn, runs

    def _planned(
        self, runs: Runs, uncs: Sequence[Uncertainty], keys: Sequence[Array], duration: float, x_p0: Any, u0: Any
    ) -> Runs:
        """``runs`` with the discrete state of every planner's player computed for each run
        (:meth:`~lstmac.core.planner.Planner.plan`, with its reports in :attr:`plan_reports`)."""
        self.plan_reports = []
        init = list(runs.init)
        for j, planner in self.planners.items():
            plans = []
            for i, unc in enumerate(uncs):
                disc, report = planner.plan(self.model, unc, duration=duration, key=keys[i], x_p0=x_p0, u0=u0)
                plans.append(disc)
                self.plan_reports.append({"component": planner.kind, "run": i, **report})
            disc = plans[0] if len(uncs) == 1 else jax.tree.map(lambda *leaves: jnp.stack(leaves), *plans)
            init[j] = (init[j][0], disc)
        return runs._replace(init=tuple(init))

    def rollout(
        self,
        uncertainty: Uncertainty | Sequence[Uncertainty],
        *,
        duration: float,
        keys: Sequence[Array] | None = None,
        seeds: Sequence[int] | None = None,
        record: Sequence[str] | None = None,
        extrema: Sequence[str] = (),
        x_p0: np.ndarray | None = None,
        u0: np.ndarray | None = None,
        check: bool = True,
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Run and return NumPy arrays (batched when several uncertainties are given).

        The arguments are those of :meth:`rollout_fn`; ``check`` raises
        :class:`SimulationDiverged` on a non-finite state.

        Returns:
            ``(records, extremes)``: arrays with a leading run axis when batched.
        """
        uncs = [uncertainty] if isinstance(uncertainty, Uncertainty) else list(uncertainty)
        fn, runs = self.rollout_fn(
            uncs, duration=duration, keys=keys, seeds=seeds, record=record, extrema=extrema, x_p0=x_p0, u0=u0
        )
        if len(uncs) == 1 and fn.batched:
            uncs = uncs * int(jnp.shape(runs.scale)[0])
        traj = execute(fn, runs)
        if check:
            run_keys = self._keys_for(len(uncs), keys, seeds)
            if len(run_keys) == 1:
                run_keys = run_keys * len(uncs)

            def noise_free(i: int, n: int) -> bool:
                return self._finite_without_noise(uncs[i], run_keys[i], n, x_p0, u0)

            self._raise_if_diverged(np.asarray(traj.diverged_step).reshape(-1), uncs, fn.batched, noise_free)
        return traj.to_numpy()

    def _finite_without_noise(self, unc: Uncertainty, key: Array, n_steps: int, x_p0: Any, u0: Any) -> bool:
        """Whether run ``key`` on ``unc`` stays finite for ``n_steps`` steps with the same loop, delay
        included, but no sensor noise (to tell a divergence that the noise causes)."""
        sens = self.sensors
        quiet = (
            None
            if not sens.delay
            else Sensors(None, delay=sens.delay, delay_on=sens.delay_on, n_p=self.design.plant.n_p)
        )
        sim = Simulator(
            self.design,
            self.components,
            actuator=self.actuator,
            reference=self.reference,
            dt=self.dt,
            solver=self.solver,
            sensors=quiet,
            sampling=self.sampling,
        )
        fn, runs = sim.rollout_fn(unc, duration=max(1, n_steps) * self.dt, keys=[key], record=(), x_p0=x_p0, u0=u0)
        return int(execute(fn, runs).diverged_step) < 0

    def _raise_if_diverged(
        self, bad: np.ndarray, uncs: Sequence[Uncertainty], batched: bool, noise_free: Any = None
    ) -> None:
        failed = np.nonzero(bad >= 0)[0]
        if failed.size == 0:
            return
        i = int(failed[0])
        k = int(bad[i])
        t0 = k * self.dt
        unc = uncs[i]
        seg = unc.segment_index(t0 + 0.5 * self.dt)
        where = f"run {i} of the batch ({failed.size} failed), " if batched else ""
        # the command is a function of time alone: if it is not finite there, it is the cause
        times = (t0, t0 + 0.5 * self.dt, t0 + self.dt)
        r_vals = [np.asarray(self.reference(jnp.asarray(tc), jnp.asarray(t0 + 0.5 * self.dt))) for tc in times]
        if not all(np.all(np.isfinite(rv)) for rv in r_vals):
            raise SimulationDiverged(
                f"simulation diverged: {where}the command r(t) is not finite (inf or NaN) during the step from "
                f"t = {t0:.4f} s to {t0 + self.dt:.4f} s: check the reference, not the uncertainty",
                time=t0,
                step=k,
                segment=seg,
                segment_label="reference",
                run=i if batched else None,
            )
        # with noisy sensors, the same run without the noise tells whether the noise is the cause
        if self.sensors is not None and self.sensors.noisy and noise_free is not None and noise_free(i, k + 1):
            std = ", ".join(f"{v:.3g}" for v in np.asarray(self.sensors.noise_std))
            raise SimulationDiverged(
                f"simulation diverged: {where}the state became non-finite (inf or NaN) during the step from "
                f"t = {t0:.4f} s to {t0 + self.dt:.4f} s, and the same run without sensor noise stays finite there: "
                f"the sensor noise (noise_std = [{std}]) is the cause, not the uncertainty; lower [sensors] noise_std",
                time=t0,
                step=k,
                segment=seg,
                segment_label="sensor noise",
                run=i if batched else None,
            )
        raise SimulationDiverged(
            f"simulation diverged: {where}the state became non-finite (inf or NaN) during the step "
            f"from t = {t0:.4f} s to {t0 + self.dt:.4f} s, in uncertainty '{unc.name}' "
            f"{unc.describe_segment(seg)}",
            time=t0,
            step=k,
            segment=seg,
            segment_label=unc.segments[seg].label,
            run=i if batched else None,
        )

    def run(
        self,
        uncertainty: Uncertainty,
        *,
        duration: float,
        seed: int = 0,
        key: Array | None = None,
        x_p0: np.ndarray | None = None,
        config: dict | None = None,
    ) -> SimulationResult:
        """Simulate one run and return a :class:`~lstmac.SimulationResult`."""
        if not isinstance(uncertainty, Uncertainty):
            raise ConfigError(
                f"run() takes one Uncertainty, got {type(uncertainty).__name__} (use run_batch for several)"
            )
        recs, _ = self.rollout(
            uncertainty, duration=duration, keys=None if key is None else [key], seeds=[check_seed(seed)], x_p0=x_p0
        )
        return SimulationResult(
            recs, self.design, uncertainty, self.reference, self.dt, seed, config, roles=self.signal_roles()
        )

    def run_batch(
        self,
        uncertainties: Sequence[Uncertainty],
        *,
        duration: float,
        seeds: Sequence[int] | None = None,
        record: Sequence[str] | None = None,
    ) -> BatchResult:
        """Simulate a batch (one run per uncertainty) and return a :class:`~lstmac.BatchResult`."""
        uncs = list(uncertainties)
        seeds = [0] * len(uncs) if seeds is None else list(seeds)
        if len(seeds) == 1:
            seeds = seeds * len(uncs)
        recs, _ = self.rollout(uncs, duration=duration, seeds=seeds, record=record)
        return BatchResult(recs, self.design, uncs, self.reference, self.dt, seeds, roles=self.signal_roles())
