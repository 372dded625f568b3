"""Closed-loop training of the LSTM compensator (paper Section III-A, SPEC section 2).

Each episode runs the closed loop on f_train with the current LSTM in the loop
(scales alternating 0.2 / 2, the gain k_lstm ramping from 0 to 1), records the
LSTM's inputs and the target ``-f_tilde = f_hat - f`` at its sampling instants,
and takes Adam steps on the MSE between the LSTM's outputs on that sequence and
the target (minibatch 1: the episode's sequence).  The rollout, the backward pass
through the sequence and the optimiser update are one jitted function, batched
over seeds with ``vmap``.

The default recipe (``method = "recipe"``) adds two things to the paper's plain
method (``method = "paper"``), see docs/training.md:

* the zero-error offset: ``u_lstm = LSTM(e) - LSTM(e = 0)`` in the loop and in the loss;
* keeping the parameters with the best validation score (never f_test).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import equinox as eqx
import numpy as np
import optax

from ._errors import ConfigError
from ._jax import Array, batch_devices, jax, jnp
from .baseline import ClosedLoopDesign
from .controllers.ann import AdaptiveNN
from .controllers.lstm import LSTMCompensator, LSTMNet
from .simulator import ClosedLoop, Simulator, _layout, _rollout, full_batch, steps_for
from .uncertainty import Segment, Uncertainty

__all__ = ["TrainSettings", "Trainer", "make_optimizer", "validation_set", "random_schedules", "ramp"]


# ------------------------------------------------------------------ settings
@dataclass(frozen=True)
class TrainSettings:
    """Training hyper-parameters (the pydantic ``TrainConfig`` resolves to this).

    Defaults: the paper's optimiser (Adam, lr 1e-3, coupled L2 1e-4 on the weights,
    betas 0.9 / 0.999, per-parameter gradient clipping at norm 1 as MATLAB's
    ``l2norm``, minibatch 1, MSE) and lstmac's recipe (zero offset, best-validation
    checkpoint).  Episodes, ramp length, gradient steps, T and the hidden size are
    lstmac's choices (the paper does not give them), documented in docs/training.md.
    """

    episodes: int = 600
    ramp_episodes: int = 30
    grad_steps: int = 1
    scales: tuple[float, ...] = (0.2, 2.0)
    duration: float = 60.0
    hidden_size: int = 128
    period: int = 1
    lr: float = 1e-3
    l2: float = 1e-4
    beta1: float = 0.9
    beta2: float = 0.999
    clip: float = 1.0
    clip_mode: str = "per-parameter"
    zero_offset: bool = True
    keep_best: bool = True
    keep_best_from: int | None = None
    output_penalty: float = 0.0
    relative_loss: bool = True
    ema: float = 0.9
    offset_samples: int = 1000
    val_every: int = 5
    val_scales: tuple[float, ...] = (0.5, 1.0)
    val_random: int = 4
    val_random_gain: float = 2.0
    checkpoint_every: int = 20
    rate_info: bool = False

    def __post_init__(self) -> None:
        if self.episodes < 1 or self.ramp_episodes < 0 or self.grad_steps < 1:
            raise ConfigError("episodes and grad_steps must be >= 1 and ramp_episodes >= 0")
        if self.keep_best_from is not None and self.keep_best_from < 0:
            raise ConfigError(f"keep_best_from must be >= 0, got {self.keep_best_from}")
        if self.val_every < 1 or self.checkpoint_every < 1:
            raise ConfigError("val_every and checkpoint_every must be >= 1")
        if not self.scales:
            raise ConfigError("give at least one training scale")
        if not 0.0 <= self.ema < 1.0:
            raise ConfigError(f"ema must be in [0, 1), got {self.ema}")
        if self.clip_mode not in ("per-parameter", "global", "none"):
            raise ConfigError(f"clip_mode must be per-parameter, global or none, got {self.clip_mode!r}")


def ramp(episode: int, ramp_episodes: int) -> float:
    """k_lstm for an episode: linear from 0 (episode 0) to 1 (episode ``ramp_episodes``), then 1."""
    if ramp_episodes <= 0:
        return 1.0
    return min(1.0, episode / ramp_episodes)


def _weight_mask(params: LSTMNet) -> LSTMNet:
    """True on weight matrices, False on biases (MATLAB regularises weights only)."""
    mask = jax.tree.map(lambda _: False, params)
    return eqx.tree_at(lambda p: (p.cell.weight_ih, p.cell.weight_hh, p.head.weight), mask, (True, True, True))


def _clip_per_parameter(max_norm: float) -> optax.GradientTransformation:
    """Scale each parameter's gradient to L2 norm <= max_norm (MATLAB's 'l2norm' method)."""

    def fn(updates: Any, params: Any = None) -> Any:
        def clip(g: Array) -> Array:
            norm = jnp.sqrt(jnp.sum(g * g))
            return g * jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-300))

        return jax.tree.map(clip, updates)

    return optax.stateless(fn)


def make_optimizer(s: TrainSettings, params: LSTMNet) -> optax.GradientTransformation:
    """Adam with coupled L2 (added to the gradient, as MATLAB's L2Regularization) and clipping."""
    parts = [optax.add_decayed_weights(s.l2, mask=_weight_mask(params))]
    if s.clip_mode == "per-parameter":
        parts.append(_clip_per_parameter(s.clip))
    elif s.clip_mode == "global":
        parts.append(optax.clip_by_global_norm(s.clip))
    parts += [optax.scale_by_adam(b1=s.beta1, b2=s.beta2, eps=1e-8), optax.scale(-s.lr)]
    return optax.chain(*parts)


# --------------------------------------------------------------- validation
_TERMS = ("x1*x2", "exp(x2) - 1", "cos(x1) - 1", "x1*x2*sin(5*x1*x2)", "x2^2", "x1^2", "sin(x2)", "x2", "x1",
          "x1*x2*(x1 + x2)")


def random_schedules(count: int, *, seed: int, duration: float, state_names: Sequence[str] = ("alpha", "q"),
                     gain: float = 2.0, min_len: float = 3.0, max_len: float = 9.0) -> list[Uncertainty]:
    """Random piecewise schedules of generic terms (never f_test's), for validation.

    Each segment lasts U[min_len, max_len] s (the first is uncertainty-free for 2 s)
    and is ``c * term`` with a term of :data:`_TERMS` and ``c ~ U[-gain, gain]``.
    All schedules share one function table, so they batch well.
    """
    rng = np.random.default_rng(seed)
    base = Uncertainty.from_expressions([(i, i + 1, t) for i, t in enumerate(("0", *_TERMS))], state_names)
    fns = [seg.fn for seg in base.segments]
    out = []
    for i in range(count):
        segs = [Segment(0.0, 2.0, fns[0], "0")]
        t = 2.0
        while t < duration:
            end = min(duration, t + float(rng.uniform(min_len, max_len)))
            j = int(rng.integers(1, len(fns)))
            c = float(rng.uniform(-gain, gain))
            segs.append(Segment(t, end, fns[j], f"{c:+.3f}*({_TERMS[j - 1]})", c))
            t = end
        out.append(Uncertainty(segs, name=f"random-{seed}-{i}"))
    return out


def validation_set(train_unc: Uncertainty, s: TrainSettings, *, seed: int, state_names: Sequence[str]) -> list[Uncertainty]:
    """f_train at the validation scales plus random schedules (f_test is never used)."""
    uncs = [train_unc.with_scale(k) for k in s.val_scales]
    uncs += random_schedules(s.val_random, seed=10_000 + seed, duration=s.duration, state_names=state_names,
                             gain=s.val_random_gain)
    return uncs


# -------------------------------------------------------------------- kernels
@dataclass
class _Kernels:
    """Jitted functions of one training set-up (shared by all seeds)."""

    episode: Callable[..., Any]
    validate: Callable[..., Any]


class Trainer:
    """Trains LSTM compensators for one or more seeds in parallel.

    Arguments:
        design: the closed-loop design.
        ann: the ANN component (paper settings by default).
        normalisation: ``(e_min, e_max)`` per error component.
        train_uncertainty: f_train (default preset ``paper-train``).
        settings: :class:`TrainSettings`.
        seeds: training seeds (one model each).
        actuator: actuator model in the training loop (saturation study).
        dt: step size.
    """

    def __init__(self, design: ClosedLoopDesign, ann: AdaptiveNN, normalisation: tuple[np.ndarray, np.ndarray],
                 train_uncertainty: Uncertainty, settings: TrainSettings, seeds: Sequence[int], *,
                 actuator: Any = None, dt: float = 0.01, init_from: Sequence[LSTMNet] | None = None) -> None:
        self.design = design
        self.settings = s = settings
        self.seeds = [int(x) for x in seeds]
        if not self.seeds:
            raise ConfigError("give at least one seed")
        if init_from is not None and len(init_from) != len(self.seeds):
            raise ConfigError(f"init_from has {len(init_from)} networks for {len(self.seeds)} seeds")
        self.init_from = None if init_from is None else list(init_from)
        self.train_uncertainty = train_uncertainty
        self.n_steps = steps_for(s.duration, dt)
        if self.n_steps % s.period:
            raise ConfigError(f"the duration must be a whole number of LSTM periods ({s.period} steps)")
        n_err = design.n
        net0 = LSTMNet(n_err + (1 if s.rate_info else 0), s.hidden_size, design.plant.m, key=jax.random.PRNGKey(0))
        opts = dict(period=s.period, rate_input=s.rate_info, zero_offset=s.zero_offset, offset_samples=s.offset_samples)
        self.template = LSTMCompensator(net0, normalisation[0], normalisation[1], k_lstm=0.0, **opts)
        # the training loop also records the LSTM's gates and cells, so the loss skips a forward pass
        self.train_template = LSTMCompensator(net0, normalisation[0], normalisation[1], k_lstm=0.0,
                                              record_internal=True, **opts)
        self.sim = Simulator(design, [ann, self.template], actuator=actuator, dt=dt)
        self.train_sim = Simulator(design, [ann, self.train_template], actuator=actuator, dt=dt)
        self.ann_sim = Simulator(design, [ann], actuator=actuator, dt=dt)
        self.ann = ann
        self.val_uncs = validation_set(train_uncertainty, s, seed=0, state_names=design.plant.state_names)
        self.val_seeds = list(range(len(self.val_uncs)))
        loop, run, _ = self.train_sim._inputs([train_uncertainty], [jax.random.PRNGKey(0)], None, None)
        self._loop, self._run = loop, run
        vloop, vrun, vaxes = self.sim._inputs(self.val_uncs, [jax.random.PRNGKey(k) for k in self.val_seeds], None, None)
        self._vloop, self._vrun, self._vaxes = vloop, vrun, vaxes
        self.optimizer = make_optimizer(s, self.template.net)
        self._pool: ThreadPoolExecutor | None = None
        self._vchunks: list[Any] | None = None
        self._kernels = self._build()
        self.val_reference = self._ann_only_reference()

    # --------------------------------------------------------- model pieces
    def init_params(self, seed: int, i: int | None = None) -> LSTMNet:
        """Glorot-initialised network for a seed, or the warm start ``init_from[i]``."""
        fresh = LSTMNet(self.template.net.input_size, self.settings.hidden_size, self.design.plant.m,
                        key=jax.random.fold_in(jax.random.PRNGKey(seed), 1))
        if self.init_from is None or i is None:
            return fresh
        return warm_start(self.init_from[i], fresh)

    def component(self, params: LSTMNet, k_lstm: float | Array = 1.0) -> LSTMCompensator:
        """The compensator with these weights (as used in evaluation and saved in model folders)."""
        return eqx.tree_at(lambda c: (c.net, c.k_lstm), self.template, (params, jnp.asarray(k_lstm, jnp.float64)))

    def _with_lstm(self, loop: ClosedLoop, params: LSTMNet, k: Array) -> ClosedLoop:
        comp = loop.components[1]
        comp = eqx.tree_at(lambda c: (c.net, c.k_lstm), comp, (params, jnp.asarray(k, jnp.float64)))
        return eqx.tree_at(lambda lp: lp.components[1], loop, comp)

    def _ann_only_reference(self) -> np.ndarray:
        recs, _ = self.ann_sim.rollout(self.val_uncs, duration=self.settings.duration, seeds=self.val_seeds,
                                       record=("e",), check=False)
        return self._score_parts(recs["e"])

    def _score_parts(self, e: np.ndarray) -> np.ndarray:
        n_p = self.design.plant.n_p
        ep = np.asarray(e)[..., :n_p]
        rms = np.sqrt(np.mean(ep**2, axis=-2))
        peak = np.max(np.abs(ep), axis=-2)
        return np.concatenate([rms, peak], axis=-1)  # (..., 2 n_p)

    # -------------------------------------------------------------- kernels
    def _build(self) -> _Kernels:
        s = self.settings
        n_steps, dt, solver = self.n_steps, self.sim.dt, self.sim.solver
        record = ("e", "f", "f_hat", "rate_sat", "lstm_gates", "lstm_c")
        layout = _layout(self._loop, record)
        cols: dict[str, slice] = {}
        c0 = 0
        for name, shape in layout:
            w = int(np.prod(shape)) if shape else 1
            cols[name] = slice(c0, c0 + w)
            c0 += w
        period = s.period
        template = self.template
        optimizer = self.optimizer
        loop0, run0 = self._loop, self._run
        ann = self.ann
        n_p = self.design.plant.n_p

        def loss_fn(params: LSTMNet, e_s: Array, flags: Array, target: Array, rec: tuple | None) -> Array:
            out = template.offline_outputs(params, e_s, flags, rec)
            mse = jnp.mean((out - target) ** 2)
            if s.output_penalty:
                mse = mse + s.output_penalty * jnp.mean(out**2)
            if s.relative_loss:  # every episode counts alike, whatever its scale
                mse = mse / jax.lax.stop_gradient(jnp.mean(target**2) + 1e-12)
            return mse

        def episode(params: LSTMNet, opt_state: Any, avg: LSTMNet, key: Array, scale: Array, k: Array) -> tuple:
            loop = self._with_lstm(loop0, params, k)
            k_ann, k_lstm = jax.random.split(key)
            run = run0._replace(scale=scale, init=(ann.init(k_ann), self.train_template.init(k_lstm)))
            rows, _, bad = _rollout(loop, run, n_steps, dt, solver, record, ())
            e = rows[:, cols["e"]]
            target = rows[:, cols["f_hat"]] - rows[:, cols["f"]]          # -f_tilde (eq 31)
            rate = rows[:, cols["rate_sat"]]
            prev_rate = jnp.concatenate([jnp.zeros_like(rate[:1]), rate[:-1]])  # the flag the LSTM saw
            e_s, flags, target = e[::period], prev_rate[::period], target[::period]
            rec = (rows[::period, cols["lstm_gates"]], rows[::period, cols["lstm_c"]])
            ok = bad < 0

            def one_step(carry: tuple, i: Array) -> tuple:
                p, o = carry
                # the first step's forward pass is the one the loop recorded; later steps
                # (grad_steps > 1) have new weights and recompute it
                loss, grads = jax.lax.cond(
                    i == 0,
                    lambda: jax.value_and_grad(loss_fn)(p, e_s, flags, target, rec),
                    lambda: jax.value_and_grad(loss_fn)(p, e_s, flags, target, None))
                updates, o_new = optimizer.update(grads, o, p)
                p_new = optax.apply_updates(p, updates)
                good = ok & jnp.isfinite(loss)
                p_new = jax.tree.map(lambda a, b: jnp.where(good, a, b), p_new, p)
                o_new = jax.tree.map(lambda a, b: jnp.where(good, a, b), o_new, o)
                return (p_new, o_new), loss

            (params, opt_state), losses = jax.lax.scan(one_step, (params, opt_state), jnp.arange(s.grad_steps))
            # exponential moving average of the parameters (the validated, kept model when ema > 0)
            avg = jax.tree.map(lambda a, p: s.ema * a + (1.0 - s.ema) * p, avg, params) if s.ema else params
            e_p = e[:, :n_p]
            stats = {"loss": losses[0], "diverged": ~ok, "rms_e": jnp.sqrt(jnp.mean(e_p**2, axis=0)),
                     "peak_e": jnp.max(jnp.abs(e_p), axis=0)}
            return params, opt_state, avg, stats

        vloop0 = self._vloop

        def validate(params: LSTMNet, vruns: Any) -> tuple[Array, Array]:
            # Same seeds as the ANN-only reference runs, hence the same ANN V(0).  The runs
            # go one after the other (lax.map) so that each schedule switch stays a conditional.
            loop = self._with_lstm(vloop0, params, jnp.asarray(1.0))
            rows, _, bad = jax.lax.map(lambda r: _rollout(loop, r, n_steps, dt, solver, ("e",), ()), vruns)
            return rows, bad

        return _Kernels(episode=eqx.filter_jit(episode), validate=eqx.filter_jit(validate))

    # ----------------------------------------------------------------- API
    def devices(self) -> list:
        """Seeds are spread over the CPU devices (one per core) and run concurrently."""
        return batch_devices()

    def _device(self, i: int) -> Any:
        devs = self.devices()
        return devs[i % len(devs)]

    def place(self, tree: Any, i: int) -> Any:
        """Put seed i's arrays on its device."""
        return jax.device_put(tree, self._device(i))

    def init_state(self) -> TrainState:
        params = [jax.device_put(self.init_params(sd, i), self._device(i)) for i, sd in enumerate(self.seeds)]
        opt = [jax.device_put(self.optimizer.init(p), self._device(i)) for i, p in enumerate(params)]
        S = len(self.seeds)
        return TrainState(episode=0, params=params, opt_state=opt, best_params=list(params),
                          best_score=np.full(S, np.inf), best_episode=np.full(S, -1), log=[], average=list(params))

    def episode_key(self, i: int, episode: int) -> Array:
        return jax.random.fold_in(jax.random.PRNGKey(self.seeds[i]), 1000 + episode)

    def _parallel(self, fn: Callable[[int], Any]) -> list[Any]:
        """Run ``fn(i)`` for every seed, one Python thread per device (JAX releases the GIL while
        it computes, so the seeds' computations overlap on the cores); results in seed order."""
        return self._parallel_tasks(fn, len(self.seeds))

    def _parallel_tasks(self, fn: Callable[[int], Any], n: int) -> list[Any]:
        """Run ``fn(k)`` for k < n on a pool of one thread per device; results in order."""
        workers = min(n, len(self.devices()))
        if workers <= 1:
            return [fn(i) for i in range(n)]
        if self._pool is None:
            self._pool = ThreadPoolExecutor(len(self.devices()), thread_name_prefix="lstmac-seed")
        return list(self._pool.map(fn, range(n)))

    def run_episode(self, state: TrainState) -> dict[str, np.ndarray]:
        """One episode for every seed (run concurrently); updates ``state`` in place."""
        s = self.settings
        ep = state.episode
        scale = s.scales[ep % len(s.scales)]
        k = ramp(ep, s.ramp_episodes)

        def one(i: int) -> tuple:
            dev = self._device(i)
            out = self._kernels.episode(state.params[i], state.opt_state[i], state.average[i],
                                        jax.device_put(self.episode_key(i, ep), dev),
                                        jax.device_put(jnp.asarray(scale), dev), jax.device_put(jnp.asarray(k), dev))
            return jax.block_until_ready(out)

        outs = self._parallel(one)
        state.params = [o[0] for o in outs]
        state.opt_state = [o[1] for o in outs]
        state.average = [o[2] for o in outs]
        state.episode = ep + 1
        stats = {key: np.stack([np.asarray(o[3][key]) for o in outs]) for key in outs[0][3]}
        stats["scale"] = np.full(len(self.seeds), scale)
        stats["k_lstm"] = np.full(len(self.seeds), k)
        return stats

    def _validation_chunks(self) -> list[Any]:
        """The validation runs split into one group per device (each seed's runs are spread
        over all the cores, so that 3 seeds on 2 cores keep both busy)."""
        if self._vchunks is None:
            size = len(self.val_uncs)
            vrun_all = full_batch(self._vrun, self._vaxes, size)
            bounds = np.array_split(np.arange(size), min(len(self.devices()), size))
            self._vchunks = [jax.tree.map(lambda a, b=b: a[b[0]:b[-1] + 1], vrun_all) for b in bounds if len(b)]
        return self._vchunks

    def validation_scores(self, params: Sequence[LSTMNet]) -> np.ndarray:
        """Score per seed: mean over validation runs and plant states of RMS and peak |e|,
        each divided by its ANN-only value (1 = as good as the ANN alone; lower is better)."""
        chunks = self._validation_chunks()
        devs = self.devices()
        tasks = [(i, c) for i in range(len(self.seeds)) for c in range(len(chunks))]

        def one(k: int) -> tuple:
            i, c = tasks[k]
            dev = devs[k % len(devs)]
            out = self._kernels.validate(jax.device_put(params[i], dev), jax.device_put(chunks[c], dev))
            return jax.block_until_ready(out)

        outs = self._parallel_tasks(one, len(tasks))
        results = []
        for i in range(len(self.seeds)):
            mine = [outs[k] for k, (j, _) in enumerate(tasks) if j == i]
            results.append((np.concatenate([np.asarray(r) for r, _ in mine]),
                            np.concatenate([np.asarray(b).reshape(-1) for _, b in mine])))
        scores = []
        for rows, bad in results:
            parts = self._score_parts(np.asarray(rows))  # (V, 2 n_p)
            ratio = parts / np.maximum(self.val_reference, 1e-300)
            score = float(ratio.mean())
            diverged = bool((np.asarray(bad) >= 0).any()) or not math.isfinite(score)
            scores.append(math.inf if diverged else score)
        return np.asarray(scores)

    def train(self, state: TrainState | None = None, *, progress: bool = True,
              on_checkpoint: Callable[[TrainState], None] | None = None,
              stop_after: int | None = None) -> TrainState:
        """Run (or continue) training to ``settings.episodes``.

        Arguments:
            state: a state to continue (from a checkpoint); default a fresh one.
            progress: show a tqdm bar with the live loss and validation score.
            on_checkpoint: called every ``checkpoint_every`` episodes (and at the end).
            stop_after: stop after this many episodes of this call (tests of resume).
        """
        from tqdm.auto import tqdm  # noqa: PLC0415

        s = self.settings
        state = state or self.init_state()
        bar = tqdm(total=s.episodes, initial=state.episode, disable=not progress, desc="training",
                   unit="ep", dynamic_ncols=True)
        done = 0
        last_val = state.log[-1].get("val_score") if state.log else None
        while state.episode < s.episodes:
            t0 = time.perf_counter()
            stats = self.run_episode(state)
            ep = state.episode - 1
            val = None
            # validation from the end of the ramp on (earlier weights cannot be kept)
            if (state.episode % s.val_every == 0 and state.episode >= self.keep_best_start) or state.episode == s.episodes:
                candidate = state.average if s.ema else state.params
                val = self.validation_scores(candidate)
                improved = (val < state.best_score) & (state.episode >= self.keep_best_start)
                state.best_params = [new if (better or not s.keep_best) else old
                                     for new, old, better in zip(candidate, state.best_params, improved)]
                state.best_episode = np.where(improved, ep + 1, state.best_episode)
                state.best_score = np.where(improved, val, state.best_score)
                last_val = val
            elapsed = time.perf_counter() - t0
            for i, sd in enumerate(self.seeds):
                row = {"seed": sd, "episode": ep + 1, "scale": float(stats["scale"][i]),
                       "k_lstm": float(stats["k_lstm"][i]), "loss": float(stats["loss"][i]),
                       "diverged": bool(stats["diverged"][i]), "seconds": elapsed}
                for j, name in enumerate(self.design.plant.state_names):
                    row[f"rms_e_{name}"] = float(stats["rms_e"][i][j])
                    row[f"peak_e_{name}"] = float(stats["peak_e"][i][j])
                row["val_score"] = float(val[i]) if val is not None else math.nan
                row["best_score"] = float(state.best_score[i])
                state.log.append(row)
            bar.update(1)
            shown = {"loss": f"{np.median(stats['loss']):.3g}"}
            if last_val is not None:
                shown["val"] = f"{np.median(last_val):.3g}"
            bar.set_postfix(shown)
            done += 1
            if on_checkpoint and (state.episode % s.checkpoint_every == 0 or state.episode == s.episodes):
                on_checkpoint(state)
            if stop_after is not None and done >= stop_after:
                break
        bar.close()
        return state

    @property
    def keep_best_start(self) -> int:
        """First episode whose weights may be kept as the best: by default the end of the
        k_lstm ramp (a model validated at k_lstm = 1 must also have been trained at full
        gain), never after the last episode."""
        s = self.settings
        start = s.ramp_episodes if s.keep_best_from is None else s.keep_best_from
        return min(start, s.episodes)

    def final_params(self, state: TrainState) -> list[LSTMNet]:
        """The kept parameters per seed: the best-validation ones with ``keep_best``, else the last
        (their moving average when ``ema > 0``)."""
        if self.settings.keep_best:
            return list(state.best_params)
        return list(state.average if self.settings.ema else state.params)


def warm_start(source: LSTMNet, target: LSTMNet) -> LSTMNet:
    """``target`` (the shapes to train) initialised from a trained ``source``.

    Same hidden and output sizes are required; extra inputs of ``target`` (the rate flag
    of the saturation study) start with zero weights, so the warm-started network first
    behaves exactly like ``source``.
    """
    if (source.hidden_size, source.output_size) != (target.hidden_size, target.output_size):
        raise ConfigError(f"cannot warm start a {target.hidden_size}-unit LSTM from a {source.hidden_size}-unit one")
    extra = target.input_size - source.input_size
    if extra < 0:
        raise ConfigError(f"cannot warm start a {target.input_size}-input LSTM from a {source.input_size}-input one")
    W_ih = jnp.concatenate([source.cell.weight_ih, jnp.zeros((source.cell.weight_ih.shape[0], extra))], axis=1)
    return eqx.tree_at(lambda n: (n.cell.weight_ih, n.cell.weight_hh, n.cell.bias, n.head.weight, n.head.bias), target,
                       (W_ih, source.cell.weight_hh, source.cell.bias, source.head.weight, source.head.bias))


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
