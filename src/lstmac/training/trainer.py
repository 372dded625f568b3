"""Closed-loop training of the compensator (paper Section III-A, docs/method.md section 2).

Each episode runs the closed loop on f_train with the current network in the loop
(scales alternating 0.2 / 2, the gain k_lstm ramping from 0 to 1), records the
network's inputs and the target ``-f_tilde = f_hat - f`` at its sampling instants,
and takes Adam steps on the MSE between the network's outputs on that sequence and
the target (minibatch 1: the episode's sequence).  The rollout (the simulator's public
:meth:`~lstmac.Simulator.rollout_fn`), the backward pass through the sequence and the
optimiser update are one jitted function; the seeds run concurrently in the worker pool of
:mod:`lstmac.training.seeds`.

The default recipe (``method = "recipe"``) adds four things to the paper's plain
method (``method = "paper"``), see docs/training.md:

* the zero-error offset: ``u_lstm = N(e) - N(e = 0)`` in the loop and in the loss;
* the relative loss: each episode's MSE divided by its target power;
* an exponential moving average (0.9) of the weights, which is what is validated and kept;
* keeping the parameters with the best validation score (never f_test), from the end of
  the k_lstm ramp on.

:class:`~lstmac.config.training.TrainConfig` holds every default; :class:`~lstmac.config.training.TrainHyperparams`
is its resolved form (:mod:`lstmac.config.training`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import equinox as eqx
import numpy as np
import optax
from tqdm.auto import tqdm

from lstmac._errors import ConfigError
from lstmac._faults import fault_point
from lstmac._jax import Array, batch_devices, jax, jnp, task_device
from lstmac._threads import Watchdog, run_concurrently
from lstmac.config.training import TrainHyperparams
from lstmac.controllers.compensator import Compensator, input_widths
from lstmac.controllers.networks import NETWORKS, RecurrentNetwork
from lstmac.core.actuator import Actuator
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import Component
from lstmac.core.gradients import Detach, Truncate
from lstmac.core.rollout import Trajectory
from lstmac.core.sensors import Sensors
from lstmac.core.simulator import Simulator, execute, steps_for
from lstmac.core.uncertainty import Uncertainty
from lstmac.training.normalisation import Normalisation
from lstmac.training.optimiser import make_optimizer
from lstmac.training.seeds import SeedPool
from lstmac.training.validation import validation_set

__all__ = ["Trainer", "TrainState", "ramp"]


def _guarded_update(optimizer: Any, p: Any, o: Any, grads: Any, loss: Array, ok: Array) -> tuple[Any, Any, Array]:
    """One optimiser step, kept only if the rollout held and the loss and every gradient are finite:
    an overflowed gradient (inf or NaN; float32 BPTT can overflow where float64 does not) would make
    the clipped update NaN, so the step is skipped, as after a diverged rollout.  Returns
    ``(params, opt_state, kept)``."""
    updates, o_new = optimizer.update(grads, o, p)
    p_new = optax.apply_updates(p, updates)
    finite = jnp.all(jnp.asarray([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grads)]))
    good = ok & jnp.isfinite(loss) & finite
    p_new = jax.tree.map(lambda a, b: jnp.where(good, a, b), p_new, p)
    o_new = jax.tree.map(lambda a, b: jnp.where(good, a, b), o_new, o)
    return p_new, o_new, good


def ramp(episode: int, ramp_episodes: int) -> float:
    """k_lstm for an episode: linear from 0 (episode 0) to 1 (episode ``ramp_episodes``), then 1."""
    if ramp_episodes <= 0:
        return 1.0
    return min(1.0, episode / ramp_episodes)


@dataclass
class _Kernels:
    """Jitted functions of one training set-up (shared by all seeds)."""

    episode: Callable[..., Any]


class Trainer:
    """Trains compensators for one or more seeds in parallel (one Python thread per CPU device).

    Arguments:
        design: the closed-loop design.
        base: the base law the compensator trains over (the ANN, or any component; ``[train] base``),
            or None: the compensator over the baseline alone (its target then the whole f).
        normalisation: ``(e_min, e_max)`` per error component, or a
            :class:`~lstmac.training.normalisation.Normalisation` (needed for other inputs than the
            paper's, ``hyperparams.inputs``: it holds their constants).
        train_uncertainty: the training schedule (f_train: ``get_uncertainty("paper-train")``).
        hyperparams: the resolved hyper-parameters (:class:`~lstmac.config.training.TrainHyperparams`).
        seeds: training seeds (one model each).
        actuator: actuator model in the training loop (saturation study; its lag too).
        sensors: sensor noise and transport delay in the training loop (the real setting;
            default none).
        dt: step size.
        init_from: warm-start networks, one per seed.

    The network kind is ``hyperparams.network`` (:data:`lstmac.controllers.networks.NETWORKS`);
    nothing here depends on which network it is.
    """

    def __init__(
        self,
        design: ClosedLoopDesign,
        base: Component | None,
        normalisation: tuple[np.ndarray, np.ndarray] | Normalisation,
        train_uncertainty: Uncertainty,
        hyperparams: TrainHyperparams,
        seeds: Sequence[int],
        *,
        actuator: Actuator | None = None,
        dt: float = 0.01,
        init_from: Sequence[RecurrentNetwork] | None = None,
        sensors: Sensors | None = None,
        sampling: str = "stage",
    ) -> None:
        self.design = design
        self.hyperparams = s = hyperparams
        self.seeds = [int(x) for x in seeds]
        if not self.seeds:
            raise ConfigError("give at least one seed")
        if init_from is not None and len(init_from) != len(self.seeds):
            raise ConfigError(f"init_from has {len(init_from)} networks for {len(self.seeds)} seeds")
        self.init_from = None if init_from is None else list(init_from)
        if s.keep_start and (init_from is None or not s.keep_best):
            raise ConfigError(
                "[train] keep_start scores the warm start's weights: it needs keep_best = true and a warm "
                "start (an init model)"
            )
        self.train_uncertainty = train_uncertainty
        self.n_steps = steps_for(s.duration, dt)
        if self.n_steps % s.period:
            raise ConfigError(f"the duration must be a whole number of compensator periods ({s.period} steps)")
        self.network = NETWORKS[s.network]
        inputs = s.input_names
        if isinstance(normalisation, Normalisation):
            error_constants = (normalisation.e_min, normalisation.e_max)
            constants = normalisation.input_constants
            normalised = tuple(i for i in inputs if i != "flag")  # the flag is not normalised
            if not s.plain_inputs and tuple(i for i in normalisation.inputs if i != "flag") != normalised:
                raise ConfigError(
                    f"the normalisation holds the constants of the inputs {list(normalisation.inputs) or ['error']}, "
                    f"the compensator's are {list(inputs)}"
                )
        else:
            if not s.plain_inputs:
                raise ConfigError(
                    f"the compensator's inputs {list(inputs)} need a Normalisation with their constants "
                    "(normalisation_constants(..., probe=...)), not the error's (e_min, e_max)"
                )
            error_constants = constants = (np.asarray(normalisation[0]), np.asarray(normalisation[1]))
        n_raw = sum(w for w in input_widths(inputs, design.n, design.plant.m).values())
        net0 = self.network.create(n_raw, s.hidden_size, design.plant.m, key=jax.random.PRNGKey(0))
        opts = dict(
            period=s.period,
            inputs=inputs,
            design=design if not s.plain_inputs else None,
            dt=dt if not s.plain_inputs else None,
            position=s.position,
            zero_offset=s.zero_offset,
            offset_samples=s.offset_samples,
            precision=s.precision,
        )
        self.template = Compensator(net0, constants[0], constants[1], k_lstm=0.0, **opts)
        # the training loop also records the network's internals, so the loss skips a forward pass, and
        # (other inputs than the paper's) the raw input the network saw
        self.train_template = Compensator(
            net0,
            constants[0],
            constants[1],
            k_lstm=0.0,
            record_internal=True,
            record_input=not s.plain_inputs,
            **opts,
        )
        self.bases: tuple[Component, ...] = () if base is None else (base,)
        self.sim = Simulator(
            design, [*self.bases, self.template], actuator=actuator, dt=dt, sensors=sensors, sampling=sampling
        )
        self.differentiable = s.method == "differentiable"
        # the differentiable method's loop differentiates the actuator's clips with a surrogate
        # (backward pass only: its forward values, and every evaluation, stay exact)
        train_act = actuator.with_surrogate(s.surrogate) if self.differentiable and actuator is not None else actuator
        self.train_sim = Simulator(
            design, [*self.bases, self.train_template], actuator=train_act, dt=dt, sensors=sensors, sampling=sampling
        )
        self.dt = dt
        #: the error's constants (the differentiable cost's scales) and the network inputs'
        self.normalisation = (np.asarray(error_constants[0], dtype=float), np.asarray(error_constants[1], dtype=float))
        self.input_normalisation = (np.asarray(constants[0], dtype=float), np.asarray(constants[1], dtype=float))
        rate = np.asarray(getattr(actuator, "rate_max", np.full(design.plant.m, np.inf)), dtype=float)
        self.rate_scale = np.where(np.isfinite(rate), rate, 1.0)
        self.base = base
        self.val_uncs = validation_set(train_uncertainty, s, seed=0, state_names=design.plant.state_names)
        # the generator's train-split schedules, selected once: the first `generator` for the episodes,
        # the next `val_generator` (at their own scale) for the validation
        picked = self._generator_schedules(s.generator + s.val_generator)
        self.val_uncs += picked[s.generator :]
        self.val_seeds = list(range(len(self.val_uncs)))
        self.internals = tuple(net0.internal_signals())
        record = ("e", "u", "rate_sat") if self.differentiable else ("e", "f", "f_hat", "rate_sat", *self.internals)
        if not self.differentiable and not s.plain_inputs:
            record = (*record, self.train_template.input_name)
        # the episodes' schedules: the training schedule at each of its scales, then (generator > 0)
        # schedules of the generator's train split, in rotation; one compiled loop serves them all
        self.train_uncertainties = [train_uncertainty] + picked[: s.generator]
        self.rotation = [(0, float(sc)) for sc in s.scales] + [
            (j, 1.0) for j in range(1, len(self.train_uncertainties))
        ]
        self.one_run = len(self.train_uncertainties) > 1
        self.train_fn, self.train_runs = self.train_sim.rollout_fn(
            self.train_uncertainties if self.one_run else train_uncertainty,
            duration=s.duration,
            keys=[jax.random.PRNGKey(0)] * len(self.train_uncertainties),
            record=record,
            one_run=self.one_run,
            gradients=(
                *((Truncate(s.truncate),) if self.differentiable and s.truncate else ()),
                *((Detach((0,)),) if self.differentiable and not s.base_gradient and self.bases else ()),
            ),
        )  # component 0: the base law
        self.val_fn, self.val_runs = self.sim.rollout_fn(
            self.val_uncs, duration=s.duration, keys=[jax.random.PRNGKey(k) for k in self.val_seeds], record=("e",)
        )
        self.optimizer = make_optimizer(s, self.template.net)
        self._seeds = SeedPool(len(batch_devices()))
        self._kernels = self._build()
        self.val_reference = self._ann_only_reference()

    # --------------------------------------------------------- model pieces
    def init_params(self, seed: int, i: int | None = None) -> RecurrentNetwork:
        """Glorot-initialised network for a seed, or the warm start ``init_from[i]``."""
        fresh = self.network.create(
            self.template.net.input_size,
            self.hyperparams.hidden_size,
            self.design.plant.m,
            key=jax.random.fold_in(jax.random.PRNGKey(seed), 1),
        )
        if self.init_from is None or i is None:
            return fresh
        return fresh.warm_start(self.init_from[i])

    def component(self, params: RecurrentNetwork, k_lstm: float | Array = 1.0) -> Compensator:
        """The compensator with these weights (as used in evaluation and saved in model folders)."""
        return self.template.with_network(params, k_lstm)

    def episode_trajectory(
        self, params: RecurrentNetwork, key: Array, scale: Array, k: Array, schedule: Array | int = 0
    ) -> Trajectory:
        """The training rollout of one episode (a :class:`~lstmac.Trajectory`) on schedule ``schedule``
        of ``train_uncertainties`` (0: the training schedule); jittable and differentiable."""
        k_ann, k_lstm = jax.random.split(key)
        comp = self.train_template.with_network(params, k)
        runs = self.train_runs.take(schedule) if self.one_run else self.train_runs
        runs = runs._replace(scale=scale, init=(*(b.init(k_ann) for b in self.bases), comp.init(k_lstm)))
        return self.train_fn(runs, (*self.bases, comp))

    def _generator_schedules(self, n: int) -> list[Uncertainty]:
        """The first ``n`` schedules of the generator's train split (seed 0) on which the base law
        alone holds in the training loop (a schedule that defeats it teaches nothing)."""
        if n == 0:
            return []
        from lstmac.core.generator import ScheduleGenerator

        s = self.hyperparams
        gen = ScheduleGenerator(self.design, self.sim.reference, duration=s.duration)
        base = Simulator(
            self.design,
            list(self.bases),
            actuator=self.sim.actuator,
            dt=self.sim.dt,
            sensors=self.sim.sensors,
            reference=self.sim.reference,
            sampling=self.sim.sampling,
        )
        chosen: list[Uncertainty] = []
        # batches of twice the training's count (as before val_generator existed: the same runs, since
        # a run's seed is its place in the batch, so the training episodes keep their schedules)
        batch = 2 * (s.generator or n)
        for start in range(0, 10 * batch * -(-n // (batch // 2)), batch):
            cands = [gen.schedule(i, seed=0, split="train") for i in range(start, start + batch)]
            fn, runs = base.rollout_fn(cands, duration=s.duration, seeds=list(range(len(cands))), record=("e",))
            ok = np.ravel(np.asarray(execute(fn, runs).diverged_step)) < 0
            chosen += [u for u, good in zip(cands, ok) if good]
            if len(chosen) >= n:
                return chosen[:n]
        raise ConfigError(
            f"fewer than {n} of the generator's first {start + batch} train schedules hold for the base "
            "law alone in the training loop: lower [train] generator or val_generator"
        )

    def _ann_only_reference(self) -> np.ndarray:
        """The validation runs' score parts with the ANN alone: the validation loop itself with
        k_lstm = 0, whose u_lstm adds exactly 0, so the numbers are those of a loop without the
        compensator, and there is no second loop to compile."""
        off = self.template.with_network(self.template.net, 0.0)
        traj = execute(self.val_fn, self.val_runs, (*self.bases, off))
        return self._score_parts(np.asarray(traj["e"]))

    def _score_parts(self, e: np.ndarray) -> np.ndarray:
        n_p = self.design.plant.n_p
        ep = np.asarray(e)[..., :n_p]
        rms = np.sqrt(np.mean(ep**2, axis=-2))
        peak = np.max(np.abs(ep), axis=-2)
        return np.concatenate([rms, peak], axis=-1)  # (..., 2 n_p)

    # -------------------------------------------------------------- kernels
    def _build(self) -> _Kernels:
        s = self.hyperparams
        period = s.period
        # the loss and its BPTT run in float64 whatever the loop's precision: a float32 BPTT overflows
        # (inf gradients) where float64 only grows large and is clipped (docs/performance.md)
        template = self.template.with_precision("float64")
        optimizer = self.optimizer
        internals = self.internals
        n_p = self.design.plant.n_p
        plain = s.plain_inputs
        input_name = self.train_template.input_name

        def loss_fn(
            params: RecurrentNetwork, e_s: Array, flags: Array | None, target: Array, rec: dict | None
        ) -> Array:
            out = template.offline_outputs(params, e_s, flags, rec)
            mse = jnp.mean((out - target) ** 2)
            if s.output_penalty:
                mse = mse + s.output_penalty * jnp.mean(out**2)
            if s.relative_loss:  # every episode counts alike, whatever its scale
                mse = mse / jax.lax.stop_gradient(jnp.mean(target**2) + 1e-12)
            return mse

        def episode(
            params: RecurrentNetwork,
            opt_state: Any,
            avg: RecurrentNetwork,
            key: Array,
            scale: Array,
            k: Array,
            schedule: Array,
        ) -> tuple:
            traj = self.episode_trajectory(params, key, scale, k, schedule)
            e = traj["e"]
            target = traj["f_hat"] - traj["f"]  # -f_tilde (eq 31)
            if plain:
                rate = traj["rate_sat"]
                prev_rate = jnp.concatenate([jnp.zeros_like(rate[:1]), rate[:-1]])  # the flag the network saw
                e_s, flags, target = e[::period], prev_rate[::period], target[::period]
            else:  # the raw input the network saw, as the loop recorded it
                e_s, flags, target = traj[input_name][::period], None, target[::period]
            rec = {name: traj[name][::period] for name in internals}
            ok = traj.diverged_step < 0

            def one_step(carry: tuple, i: Array) -> tuple:
                p, o = carry
                # the first step's forward pass is the one the loop recorded; later steps
                # (grad_steps > 1) have new weights and recompute it
                loss, grads = jax.lax.cond(
                    i == 0,
                    lambda: jax.value_and_grad(loss_fn)(p, e_s, flags, target, rec),
                    lambda: jax.value_and_grad(loss_fn)(p, e_s, flags, target, None),
                )
                p_new, o_new, good = _guarded_update(optimizer, p, o, grads, loss, ok)
                return (p_new, o_new), (loss, ok & ~good)

            (params, opt_state), (losses, skipped) = jax.lax.scan(
                one_step, (params, opt_state), jnp.arange(s.grad_steps)
            )
            # exponential moving average of the parameters (the validated, kept model when ema > 0)
            avg = jax.tree.map(lambda a, p: s.ema * a + (1.0 - s.ema) * p, avg, params) if s.ema else params
            e_p = e[:, :n_p]
            stats = {
                "loss": losses[0],
                "diverged": ~ok,
                "gradient_overflow": jnp.any(skipped),
                "rms_e": jnp.sqrt(jnp.mean(e_p**2, axis=0)),
                "peak_e": jnp.max(jnp.abs(e_p), axis=0),
            }
            return params, opt_state, avg, stats

        if self.differentiable:
            return _Kernels(episode=eqx.filter_jit(self._differentiable_episode()))
        return _Kernels(episode=eqx.filter_jit(episode))

    def tracking_cost(self, traj: Trajectory) -> Array:
        """The differentiable method's cost of one closed-loop trajectory (lower is better):

        ``mean_k |e_p,k / s|^2 + w_peak * P^2 + w_rate * mean_k |du_k / (R dt)|^2`` where ``s`` is the
        network's normalisation half-range of each plant error, ``P = log(mean_k exp(beta |e_y,k| /
        s_y)) / beta`` the smooth peak of the output error (at most its exact peak, in the same unit),
        ``du_k`` the applied input's move over a step and ``R`` the rate limit (1 per second without
        one).  The weights are ``tracking_peak``, ``tracking_rate`` and ``peak_sharpness``."""
        s = self.hyperparams
        n_p = self.design.plant.n_p
        lo, hi = self.normalisation
        scale = jnp.maximum(jnp.asarray((hi - lo)[:n_p]) / 2.0, 1e-12)
        C = jnp.asarray(self.design.plant.C_p)[:, 0]
        e_p = traj["e"][:, :n_p]
        track = jnp.mean(jnp.sum((e_p / scale) ** 2, axis=-1))
        y_scale = jnp.abs(C) @ scale
        z = s.peak_sharpness * jnp.abs(e_p @ C) / y_scale
        peak = (jax.scipy.special.logsumexp(z) - jnp.log(z.shape[0])) / s.peak_sharpness
        du = jnp.diff(traj["u"], axis=0) / (self.dt * jnp.asarray(self.rate_scale))
        rate = jnp.mean(jnp.sum(du**2, axis=-1))
        return track + s.tracking_peak * peak**2 + s.tracking_rate * rate

    def _differentiable_episode(self) -> Callable[..., Any]:
        """The jitted episode of the differentiable method: the tracking cost of the episode's closed
        loop, its gradient through the loop (the network, the ANN, the plant, the actuator with its
        surrogate, the lag, the delay), and the optimiser step."""
        s = self.hyperparams
        optimizer = self.optimizer
        n_p = self.design.plant.n_p

        def loss_fn(
            params: RecurrentNetwork, key: Array, scale: Array, k: Array, schedule: Array
        ) -> tuple[Array, tuple]:
            traj = self.episode_trajectory(params, key, scale, k, schedule)
            cost = self.tracking_cost(traj)
            # relative: the log of the cost, so that an episode at scale 0.2 counts as one at 2
            loss = jnp.log(cost + 1e-30) if s.relative_loss else cost
            e_p = traj["e"][:, :n_p]
            return loss, (traj.diverged_step < 0, jnp.sqrt(jnp.mean(e_p**2, axis=0)), jnp.max(jnp.abs(e_p), axis=0))

        def episode(
            params: RecurrentNetwork,
            opt_state: Any,
            avg: RecurrentNetwork,
            key: Array,
            scale: Array,
            k: Array,
            schedule: Array,
        ) -> tuple:
            def one_step(carry: tuple, i: Array) -> tuple:
                p, o = carry
                (loss, (ok, rms, peak)), grads = jax.value_and_grad(loss_fn, has_aux=True)(p, key, scale, k, schedule)
                p_new, o_new, good = _guarded_update(optimizer, p, o, grads, loss, ok)
                norm = jnp.sqrt(sum(jnp.sum(g**2) for g in jax.tree.leaves(grads)))
                return (p_new, o_new), (loss, ok, ok & ~good, rms, peak, norm)

            (params, opt_state), (losses, oks, skipped, rms, peak, norms) = jax.lax.scan(
                one_step, (params, opt_state), jnp.arange(s.grad_steps)
            )
            avg = jax.tree.map(lambda a, p: s.ema * a + (1.0 - s.ema) * p, avg, params) if s.ema else params
            stats = {
                "loss": losses[0],
                "diverged": ~oks[0],
                "gradient_overflow": jnp.any(skipped),
                "rms_e": rms[0],
                "peak_e": peak[0],
                "gradient_norm": norms[0],
            }
            return params, opt_state, avg, stats

        return episode

    # ----------------------------------------------------------------- API
    def devices(self) -> list:
        """One worker thread per CPU device (one per core) trains the seeds concurrently."""
        return batch_devices()

    def device_for(self, i: int) -> jax.Device:
        """Every seed computes on the one task device (its threads run concurrently whichever
        device they compute on, and one device compiles each kernel once: ``task_device``)."""
        return task_device()

    def place(self, tree: Any, i: int) -> Any:
        """Put seed i's arrays on its device."""
        return jax.device_put(tree, self.device_for(i))

    def init_state(self) -> TrainState:
        params = [jax.device_put(self.init_params(sd, i), self.device_for(i)) for i, sd in enumerate(self.seeds)]
        opt = [jax.device_put(self.optimizer.init(p), self.device_for(i)) for i, p in enumerate(params)]
        S = len(self.seeds)
        return TrainState(
            episode=0,
            params=params,
            opt_state=opt,
            best_params=list(params),
            best_score=np.full(S, np.inf),
            best_episode=np.full(S, -1),
            log=[],
            average=list(params),
        )

    def episode_key(self, i: int, episode: int) -> Array:
        return jax.random.fold_in(jax.random.PRNGKey(self.seeds[i]), 1000 + episode)

    def _episode(self, state: TrainState, i: int, ep: int, device: Any) -> tuple:
        """Seed i's episode ``ep`` on ``device``: ``(params, opt_state, average, stats)`` (stats as
        NumPy); ``state`` is not changed.  A seed's arrays are moved to ``device`` (train() leaves
        them on the device that ran the seed's last episode)."""
        s = self.hyperparams
        schedule, scale = self.rotation[ep % len(self.rotation)]
        k = ramp(ep, s.ramp_episodes)
        fault_point("episode")
        inputs = jax.device_put(
            (
                state.params[i],
                state.opt_state[i],
                state.average[i],
                self.episode_key(i, ep),
                jnp.asarray(scale),
                jnp.asarray(k),
                jnp.asarray(schedule),
            ),
            device,
        )
        p, o, a, stats = jax.block_until_ready(self._kernels.episode(*inputs))
        return p, o, a, {**jax.tree.map(np.asarray, stats), "scale": scale, "k_lstm": k, "schedule": schedule}

    def run_episode(self, state: TrainState) -> dict[str, np.ndarray]:
        """One episode for every seed in lock step (one thread per device; no validation);
        updates ``state`` in place and returns the seeds' stats stacked."""
        ep = state.episode
        outs = run_concurrently(
            [lambda i=i: self._episode(state, i, ep, self.device_for(i)) for i in range(len(self.seeds))]
        )
        fault_point("update")
        state.params, state.opt_state, state.average = ([o[j] for o in outs] for j in range(3))
        state.episode = ep + 1
        return {key: np.stack([np.asarray(o[3][key]) for o in outs]) for key in outs[0][3]}

    def validation_score(self, params: RecurrentNetwork, *, device: jax.Device | None = None) -> float:
        """One seed's validation score: the mean over validation runs and plant states of RMS and
        peak |e|, each divided by its ANN-only value (1 = as good as the ANN alone; lower is
        better; inf if a run diverged).

        The runs have the same seeds as the ANN-only reference runs, hence the same ANN V(0).
        They are spread over the devices by :func:`lstmac.core.simulator.execute`, or all run on
        ``device`` (in the calling thread).
        """
        traj = execute(
            self.val_fn, self.val_runs, (*self.bases, self.template.with_network(params, 1.0)), device=device
        )
        parts = self._score_parts(np.asarray(traj["e"]))  # (V, 2 n_p)
        ratio = parts / np.maximum(self.val_reference, 1e-300)
        score = float(ratio.mean())
        diverged = bool((np.asarray(traj.diverged_step) >= 0).any()) or not math.isfinite(score)
        return math.inf if diverged else score

    def validation_scores(self, params: Sequence[RecurrentNetwork]) -> np.ndarray:
        """:meth:`validation_score` of each seed's parameters."""
        return np.asarray([self.validation_score(p) for p in params])

    def train(
        self,
        state: TrainState | None = None,
        *,
        progress: bool = True,
        on_checkpoint: Callable[[TrainState], None] | None = None,
        stop_after: int | None = None,
    ) -> TrainState:
        """Run (or continue) training to ``hyperparams.episodes``.

        The seeds train independently between checkpoints: each worker thread (one per CPU
        device) runs one seed's next episode (and its validation when due) at a time, always taking the seed that is
        furthest behind, so 3 seeds on 2 cores keep both cores busy (a lock-step episode of
        3 seeds took two rounds of the slowest seed).  A seed's numbers do not depend on
        where or beside which seeds it runs: the same seed gives the same model.  At every
        checkpoint (``checkpoint_every``), at ``stop_after`` and at the end all seeds have
        done the same episodes, and ``on_checkpoint`` sees that state.

        Arguments:
            state: a state to continue (from a checkpoint); default a fresh one.
            progress: show a tqdm bar with the live loss and validation score.
            on_checkpoint: called every ``checkpoint_every`` episodes (and at the end).
            stop_after: stop after this many episodes of this call (tests of resume).
        """
        s = self.hyperparams
        state = state or self.init_state()
        if s.keep_start and state.episode == 0 and np.all(state.best_episode < 0):
            # the start is the first candidate (episode 0), scored once before the first episode (a resumed
            # run's checkpoint holds the score)
            for i, p in enumerate(state.params):
                score = self.validation_score(p, device=self.device_for(i))
                if np.isfinite(score):
                    state.best_params[i], state.best_score[i], state.best_episode[i] = p, score, 0
        bar = tqdm(
            total=s.episodes,
            initial=state.episode,
            disable=not progress,
            desc="training",
            unit="ep",
            dynamic_ncols=True,
        )
        first = state.episode
        self._watchdog = Watchdog("training")
        with self._watchdog:
            self._train_blocks(state, s, first, bar, on_checkpoint, stop_after)
        bar.close()
        return state

    def _train_blocks(
        self,
        state: TrainState,
        s: TrainHyperparams,
        first: int,
        bar: Any,
        on_checkpoint: Callable[[TrainState], None] | None,
        stop_after: int | None,
    ) -> None:
        while state.episode < s.episodes:
            stop = min(s.episodes, (state.episode // s.checkpoint_every + 1) * s.checkpoint_every)
            if stop_after is not None:
                stop = min(stop, first + stop_after)
            self._seeds.run_block(self, state, stop, bar)
            state.episode = stop
            if on_checkpoint and (state.episode % s.checkpoint_every == 0 or state.episode == s.episodes):
                on_checkpoint(state)
            if stop_after is not None and state.episode - first >= stop_after:
                break

    def seed_episode(self, state: TrainState, i: int, ep: int, device: jax.Device) -> dict:
        """Episode ``ep`` of seed i (and its validation when due) on ``device`` (None: seed i's own
        device, the validation spread over all); updates seed i's entries of ``state`` and
        returns its log row."""
        s = self.hyperparams
        t0 = time.perf_counter()
        dog = getattr(self, "_watchdog", None)
        if dog is not None:
            dog.beat(f"seed {self.seeds[i]}, episode {ep + 1}")
        *new, stats = self._episode(state, i, ep, self.device_for(i) if device is None else device)
        fault_point("update")
        state.params[i], state.opt_state[i], state.average[i] = new
        n_ep = ep + 1
        val = math.nan
        # validation from the end of the ramp on (earlier weights cannot be kept)
        if (n_ep % s.val_every == 0 and n_ep >= self.keep_best_start) or n_ep == s.episodes:
            candidate = state.average[i] if s.ema else state.params[i]
            val = self.validation_score(candidate, device=device)
            if val < state.best_score[i] and n_ep >= self.keep_best_start:
                state.best_params[i], state.best_score[i], state.best_episode[i] = candidate, val, n_ep
            elif not s.keep_best:
                state.best_params[i] = candidate
        row = {
            "seed": self.seeds[i],
            "episode": n_ep,
            "scale": float(stats["scale"]),
            "k_lstm": float(stats["k_lstm"]),
            "loss": float(stats["loss"]),
            "diverged": bool(stats["diverged"]),
            "gradient_overflow": bool(stats["gradient_overflow"]),
            "seconds": time.perf_counter() - t0,
        }
        for j, name in enumerate(self.design.plant.state_names):
            row[f"rms_e_{name}"] = float(stats["rms_e"][j])
            row[f"peak_e_{name}"] = float(stats["peak_e"][j])
        if self.one_run:  # which of train_uncertainties the episode ran (0: the training schedule)
            row["schedule"] = int(stats["schedule"])
        if "gradient_norm" in stats:  # the differentiable method: the gradient's global norm
            row["gradient_norm"] = float(stats["gradient_norm"])
        row["val_score"] = val
        row["best_score"] = float(state.best_score[i])
        return row

    @property
    def keep_best_start(self) -> int:
        """First episode whose weights may be kept as the best: by default the end of the
        k_lstm ramp (a model validated at k_lstm = 1 must also have been trained at full
        gain), never after the last episode."""
        s = self.hyperparams
        start = s.ramp_episodes if s.keep_best_from is None else s.keep_best_from
        return min(start, s.episodes)

    def final_params(self, state: TrainState) -> list[RecurrentNetwork]:
        """The kept parameters per seed: the best-validation ones with ``keep_best``, else the last
        (their moving average when ``ema > 0``)."""
        if self.hyperparams.keep_best:
            return list(state.best_params)
        return list(state.average if self.hyperparams.ema else state.params)


@dataclass
class TrainState:
    """Everything needed to continue training exactly: parameters, optimiser state, best so far, log."""

    episode: int
    params: list
    opt_state: list
    best_params: list
    best_score: np.ndarray
    best_episode: np.ndarray
    log: list[dict] = field(default_factory=list)
    average: list = field(default_factory=list)
    #: wall-clock seconds the training has taken to reach this state, over every invocation (a
    #: resumed run adds its own time to what its checkpoint carried)
    seconds: float = 0.0
    #: whether ``seconds`` was measured: false where it came from a checkpoint written before checkpoints
    #: carried their time (then it is the checkpoint's episodes' time, a lower bound)
    seconds_measured: bool = True
