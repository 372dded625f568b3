"""Benchmarks behind ``lstmac speed`` (and ``benchmarks/speed.py``).

Each record is ``{"name", "value", "unit", "numpy_ratio"}``; ``numpy_ratio`` is the
time of a naive reference, measured in the same run, divided by lstmac's time:
a plain NumPy loop of the same model for the rollouts (`lstmac.speed._numpy_loop`),
and plain JAX autodiff through a scanned LSTM (no hand-written BPTT, no reuse of the
loop's forward pass) for the training episode; ``null`` for compile times and the
full reproduction.  Times are the best of several repeats after compilation.

The rollout benchmarks also time a compiled floor, the Numba loops of the same model
(`lstmac.speed._numba_loop`, the ``bench`` extra): records ``rollout_*_numba_us_per_step``
and, on the JAX records, ``compiled_ratio`` = JAX time / compiled time (above 1: JAX is
slower than the floor).  Without numba those records are left out and the JAX records
carry ``compiled_ratio: null`` and a ``note``.  ``lstm_weight_stream_us`` is the time of one
product ``W_hh h`` of the 128-unit LSTM (512 x 128 float64, 0.5 MB) with the matrix in
cache: the floor of one LSTM step; ``stream_ratio`` on the LSTM rollouts is their step time divided by it.

The ``*_f32_*`` records run the network in float32 (``precision = "float32"``; the plant, reference
model and adaptive laws stay float64).  ``train_3seeds_s_per_episode`` is the wall-clock time per
episode of 3 seeds trained together (validation every 5 episodes), against the lock-step schedule.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from functools import partial
from importlib import resources
from typing import Any

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import jax, jnp
from lstmac.controllers import AdaptiveNN, LSTMCompensator, LSTMNet
from lstmac.controllers.networks import to_torch_state_dict
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.simulator import Simulator
from lstmac.core.uncertainty import get_uncertainty
from lstmac.paper.reproduce import reproduce
from lstmac.speed._numba_loop import matvec_stream_us, numba_ann_rollout, numba_available
from lstmac.speed._numpy_loop import numpy_ann_rollout
from lstmac.training import TrainHyperparams
from lstmac.training.normalisation import Normalisation
from lstmac.training.trainer import Trainer

__all__ = ["run_speed_benchmarks", "BENCHMARKS"]

Record = dict[str, Any]


def _best(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


_NO_NUMBA = "numba is not installed (pip install 'lstmac[bench]'): no compiled reference"


def _time_rollout(
    sim: Simulator, duration: float, repeats: int, numpy_steps: int, lstm: dict[str, np.ndarray] | None = None
) -> tuple[float, float, float, float | None]:
    """One paper-test rollout of seed 0, every signal recorded, and the NumPy and Numba loops of the same model.

    Returns:
        ``(us_per_step, compile_s, numpy_us_per_step, numba_us_per_step)``; the last is None
        without numba.  The Numba loop runs the same number of steps as the JAX rollout,
        once to compile (or load its cache), then best of ``repeats``.
    """
    unc = get_uncertainty("paper-test")
    n = round(duration / sim.dt) + 1
    t0 = time.perf_counter()
    sim.rollout(unc, duration=duration, seeds=[0])
    first = time.perf_counter() - t0
    best = _best(lambda: sim.rollout(unc, duration=duration, seeds=[0]), repeats)
    V0 = np.asarray(sim.init_states(jax.random.PRNGKey(0))[0][0][1])
    t0 = time.perf_counter()
    numpy_ann_rollout(sim.design, unc, V0, n_steps=numpy_steps - 1, dt=sim.dt, lstm=lstm)
    us_np = (time.perf_counter() - t0) / numpy_steps * 1e6
    us_nb = None
    if numba_available():

        def go() -> Any:
            return numba_ann_rollout(sim.design, V0, n_steps=n - 1, dt=sim.dt, uncertainty=unc, lstm=lstm)

        go()
        us_nb = _best(go, repeats) / n * 1e6
    return best / n * 1e6, max(first - best, 0.0), us_np, us_nb


def _compiled_fields(us: float, us_nb: float | None) -> Record:
    """``compiled_ratio`` (JAX / compiled) for a JAX record, with a note when there is no compiled loop."""
    if us_nb is None:
        return {"compiled_ratio": None, "note": _NO_NUMBA}
    return {"compiled_ratio": us / us_nb}


def _numba_record(name: str, us_nb: float | None, us_np: float) -> list[Record]:
    if us_nb is None:
        return []
    import numba  # noqa: PLC0415

    return [
        {
            "name": name,
            "value": us_nb,
            "unit": "us/step",
            "numpy_ratio": us_np / us_nb,
            "compiled_ratio": 1.0,
            "numba": numba.__version__,
        }
    ]


def bench_rollout_ann(repeats: int = 7, numpy_steps: int = 1500) -> list[Record]:
    """b747 ANN only, paper-test, 110 s at dt = 0.01, every signal recorded."""
    design = ClosedLoopDesign.from_plant("b747")
    sim = Simulator(design, [AdaptiveNN(design)])
    us, compile_s, us_np, us_nb = _time_rollout(sim, 110.0, repeats, numpy_steps)
    return [
        {
            "name": "rollout_ann_us_per_step",
            "value": us,
            "unit": "us/step",
            "numpy_ratio": us_np / us,
            **_compiled_fields(us, us_nb),
        },
        {"name": "rollout_ann_compile_s", "value": compile_s, "unit": "s", "numpy_ratio": None},
        {"name": "rollout_ann_numpy_us_per_step", "value": us_np, "unit": "us/step", "numpy_ratio": 1.0},
        *_numba_record("rollout_ann_numba_us_per_step", us_nb, us_np),
    ]


def bench_batch_normalisation(runs: int = 1000, repeats: int = 3, numpy_steps: int = 200) -> list[Record]:
    """The paper's normalisation workload: 1000 runs of 60 s of f_train scaled by k_f ~ U[0, 1]."""
    design = ClosedLoopDesign.from_plant("b747")
    sim = Simulator(design, [AdaptiveNN(design)])
    base = get_uncertainty("paper-train")
    rng = np.random.default_rng(0)
    scales = rng.uniform(0.0, 1.0, runs)
    uncs = [base.with_scale(float(k)) for k in scales]
    seeds = list(range(runs))

    def go() -> Any:
        return sim.rollout(uncs, duration=60.0, seeds=seeds, record=(), extrema=("e",))

    t0 = time.perf_counter()
    go()
    first = time.perf_counter() - t0
    best = _best(go, repeats)
    V0 = np.stack([np.asarray(st[0][0][1]) for st in (sim.init_states(jax.random.PRNGKey(s)) for s in seeds)])
    t0 = time.perf_counter()
    numpy_ann_rollout(design, base, V0, n_steps=numpy_steps - 1, dt=sim.dt, scales=scales)
    np_s = (time.perf_counter() - t0) / numpy_steps * 6001
    return [
        {"name": "batch1000_normalisation_s", "value": best, "unit": "s", "numpy_ratio": np_s / best},
        {
            "name": "batch1000_normalisation_compile_s",
            "value": max(first - best, 0.0),
            "unit": "s",
            "numpy_ratio": None,
        },
        {"name": "batch1000_rollouts_per_s", "value": runs / best, "unit": "rollouts/s", "numpy_ratio": np_s / best},
    ]


def bench_rollout_lstm(repeats: int = 5, numpy_steps: int = 600) -> list[Record]:
    """b747 ANN + the 128-unit LSTM (zero offset, T = dt), paper-test, 60 s, every signal recorded."""

    design = ClosedLoopDesign.from_plant("b747")
    ann = AdaptiveNN(design)
    e_min, e_max = np.array([-0.065, -0.186, -0.082]), np.array([0.071, 0.194, 0.083])
    net = LSTMNet(3, 128, 1, key=jax.random.PRNGKey(0))
    sim = Simulator(design, [ann, LSTMCompensator(net, e_min, e_max)])
    sd = {**to_torch_state_dict(net), "e_min": e_min, "e_max": e_max}
    us, compile_s, us_np, us_nb = _time_rollout(sim, 60.0, repeats, numpy_steps, lstm=sd)
    stream = _weight_stream_record(sd["lstm.weight_hh_l0"])
    sim32 = Simulator(design, [ann, LSTMCompensator(net, e_min, e_max, precision="float32")])
    unc = get_uncertainty("paper-test")
    sim32.rollout(unc, duration=60.0, seeds=[0])
    us32 = _best(lambda: sim32.rollout(unc, duration=60.0, seeds=[0]), repeats) / (round(60.0 / sim.dt) + 1) * 1e6
    return [
        {
            "name": "rollout_lstm_us_per_step",
            "value": us,
            "unit": "us/step",
            "numpy_ratio": us_np / us,
            **_compiled_fields(us, us_nb),
            "stream_ratio": us / stream["value"],
        },
        {"name": "rollout_lstm_compile_s", "value": compile_s, "unit": "s", "numpy_ratio": None},
        *_numba_record("rollout_lstm_numba_us_per_step", us_nb, us_np),
        {
            "name": "rollout_lstm_f32_us_per_step",
            "value": us32,
            "unit": "us/step",
            "numpy_ratio": us_np / us32,
            **_compiled_fields(us32, us_nb),
            "stream_ratio": us32 / stream["value"],
            "precision": "float32",
        },
        stream,
    ]


def bench_compensator_inputs(repeats: int = 5) -> list[Record]:
    """The compensator's cost per loop step by its inputs (``--only compensator_inputs``): b747, the ANN and
    a 128-unit LSTM, paper-test, 60 s, with the paper's input (the error) and with the nominal model's
    residual before it (``inputs = ["residual", "error"]``, measured and modelled position); the reference
    (``ratio``) is the paper's input, timed in the same run."""
    design = ClosedLoopDesign.from_plant("b747")
    unc = get_uncertainty("paper-test")
    n_steps = round(60.0 / 0.01) + 1
    e_min, e_max = np.array([-0.065, -0.186, -0.082]), np.array([0.071, 0.194, 0.083])
    variants = {
        "error": (("error",), "measured", e_min, e_max),
        "residual_measured": (("residual", "error"), "measured", np.r_[-0.2, e_min], np.r_[0.2, e_max]),
        "residual_modelled": (("residual", "error"), "modelled", np.r_[-0.2, e_min], np.r_[0.2, e_max]),
    }
    us: dict[str, float] = {}
    for name, (inputs, position, lo, hi) in variants.items():
        net = LSTMNet(lo.size, 128, 1, key=jax.random.PRNGKey(0))
        comp = LSTMCompensator(net, lo, hi, inputs=inputs, position=position, design=design, dt=0.01)
        sim = Simulator(design, [AdaptiveNN(design), comp])
        sim.rollout(unc, duration=60.0, seeds=[0])  # compile
        us[name] = _best(partial(sim.rollout, unc, duration=60.0, seeds=[0]), repeats) / n_steps * 1e6
    return [
        {
            "name": f"rollout_lstm_{name}_us_per_step",
            "value": value,
            "unit": "us/step",
            "numpy_ratio": None,
            "ratio": us["error"] / value,
            "reference": "rollout_lstm_error_us_per_step (the paper's input, this run)",
        }
        for name, value in us.items()
    ]


def _weight_stream_record(W_hh: np.ndarray) -> Record:
    """``lstm_weight_stream_us``: one product W_hh h with W_hh in cache, the best of the compiled loop's own
    product (`_numba_reference._matvec_acc`, when numba is there) and NumPy's (BLAS)."""
    t = matvec_stream_us(W_hh)
    candidates = {k: v for k, v in (("numba", t["numba_us"]), ("numpy", t["numpy_us"])) if v is not None}
    method = min(candidates, key=candidates.__getitem__)
    value = candidates[method]
    rec: Record = {
        "name": "lstm_weight_stream_us",
        "value": value,
        "unit": "us",
        "numpy_ratio": None,
        "method": method,
        "numba_us": t["numba_us"],
        "numpy_us": t["numpy_us"],
        "bytes": int(W_hh.size * W_hh.itemsize),
        "GB_per_s": W_hh.size * W_hh.itemsize / value * 1e-3,
    }
    if t["numba_us"] is None:
        rec["note"] = _NO_NUMBA
    return rec


def bench_train_episode(repeats: int = 5) -> list[Record]:
    """One training episode for one seed: 60 s rollout of f_train with the LSTM, then the Adam update.

    ``numpy_ratio`` here is the time of the same episode with JAX's own autodiff through
    the LSTM scan (no hand-written BPTT, no reuse of the loop's forward pass) divided by
    lstmac's: there is no NumPy BPTT to compare with.
    """

    design = ClosedLoopDesign.from_plant("b747")
    ann = AdaptiveNN(design)
    nrm = Normalisation(np.array([-0.065, -0.186, -0.082]), np.array([0.071, 0.194, 0.083]), 0, 0, "paper-train")
    trainer = Trainer(
        design, ann, (nrm.e_min, nrm.e_max), get_uncertainty("paper-train"), TrainHyperparams.defaults(), [0]
    )
    state = trainer.init_state()
    t0 = time.perf_counter()
    trainer.run_episode(state)
    first = time.perf_counter() - t0
    best = min(_timed(lambda: trainer.run_episode(state)) for _ in range(repeats))
    naive = _naive_episode_time(trainer, state, repeats)
    t32 = Trainer(
        design,
        ann,
        (nrm.e_min, nrm.e_max),
        get_uncertainty("paper-train"),
        TrainHyperparams.defaults(precision="float32"),
        [0],
    )
    st32 = t32.init_state()
    t32.run_episode(st32)
    best32 = min(_timed(lambda: t32.run_episode(st32)) for _ in range(repeats))
    return [
        {"name": "train_episode_s", "value": best, "unit": "s/episode", "numpy_ratio": naive / best},
        {"name": "train_episode_compile_s", "value": max(first - best, 0.0), "unit": "s", "numpy_ratio": None},
        {
            "name": "train_episode_f32_s",
            "value": best32,
            "unit": "s/episode",
            "numpy_ratio": naive / best32,
            "precision": "float32",
        },
    ]


def bench_train_seeds(episodes: int = 20, seeds: int = 3) -> list[Record]:
    """3 seeds trained together as ``lstmac train`` does (validation every 5 episodes), after the
    k_lstm ramp: wall-clock seconds per episode of all seeds.

    ``numpy_ratio`` here is the time of the same work in lock step, the earlier schedule
    (every seed's episode, one thread per device, then each seed's validation, one after the
    other on one device), divided by lstmac's.
    """

    design = ClosedLoopDesign.from_plant("b747")
    nrm = Normalisation(np.array([-0.065, -0.186, -0.082]), np.array([0.071, 0.194, 0.083]), 0, 0, "paper-train")
    hp = TrainHyperparams.defaults(episodes=5 + 2 * episodes, ramp_episodes=5, checkpoint_every=episodes)
    trainer = Trainer(
        design, AdaptiveNN(design), (nrm.e_min, nrm.e_max), get_uncertainty("paper-train"), hp, list(range(seeds))
    )
    state = trainer.train(progress=False, stop_after=5)  # compiles, ends the ramp
    t0 = time.perf_counter()
    state = trainer.train(state, progress=False, stop_after=episodes)
    free = (time.perf_counter() - t0) / episodes
    t0 = time.perf_counter()
    for _ in range(episodes):  # the same work in lock step
        trainer.run_episode(state)
        if state.episode % hp.val_every == 0:
            for p in state.average:
                trainer.validation_score(p, device=trainer.devices()[0])
    lockstep = (time.perf_counter() - t0) / episodes
    return [{"name": "train_3seeds_s_per_episode", "value": free, "unit": "s/episode", "numpy_ratio": lockstep / free}]


def _timed(fn: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t0


def _naive_episode_time(trainer: Any, state: Any, repeats: int) -> float:
    """The same rollout + loss, differentiated by plain JAX autodiff through an lax.scan LSTM."""

    tmpl = trainer.template
    params = state.params[0]
    key = jax.random.PRNGKey(0)

    def plain_sequence(p: Any, xs: Any) -> Any:
        def body(carry: Any, x: Any) -> Any:
            h, c = p.cell(x, carry)
            return (h, c), h

        zeros = jnp.zeros(p.hidden_size)
        _, H = jax.lax.scan(body, (zeros, zeros), xs)
        return H @ p.head.weight.T + p.head.bias

    @eqx.filter_jit
    def episode(p: Any) -> Any:
        traj = trainer.episode_trajectory(p, key, jnp.asarray(2.0), jnp.asarray(1.0))
        e, target = traj["e"], traj["f_hat"] - traj["f"]

        def loss(q: Any) -> Any:
            x = tmpl.inputs(e)
            out = plain_sequence(q, x) - plain_sequence(q, jnp.broadcast_to(tmpl.zero_input(), x.shape))
            return jnp.mean((out - target) ** 2)

        return jax.grad(loss)(p)

    episode(params)
    return min(_timed(lambda: episode(params)) for _ in range(max(2, repeats // 2)))


def bench_reproduce(seeds: int = 3, preset: str | None = None) -> list[Record]:
    """The full default ``lstmac reproduce`` with 3 seeds, in a temporary folder (or with the
    experiment preset ``preset``, e.g. ``reproduce_fast``)."""

    with tempfile.TemporaryDirectory(prefix="lstmac-bench-") as tmp:
        t0 = time.perf_counter()
        if preset is None:
            reproduce(tmp, seeds=seeds, progress=False)
        else:
            with resources.as_file(resources.files("lstmac") / "config" / "presets" / f"{preset}.toml") as cfg:
                reproduce(tmp, seeds=seeds, progress=False, config=cfg)
        total = time.perf_counter() - t0
    name = "reproduce_3seeds_s" if preset is None else f"{preset}_3seeds_s"
    rec: Record = {"name": name, "value": total, "unit": "s", "numpy_ratio": None}
    if preset is not None:
        rec["config"] = f"src/lstmac/config/presets/{preset}.toml"
    return [rec]


def bench_reproduce_fast(seeds: int = 3) -> list[Record]:
    """``lstmac reproduce --config src/lstmac/config/presets/reproduce_fast.toml``: the default
    reproduction with the network of the rollouts in float32 (docs/training.md)."""
    return bench_reproduce(seeds, preset="reproduce_fast")


def bench_reproduce_reference(seeds: int = 3) -> list[Record]:
    """``lstmac reproduce --config src/lstmac/config/presets/reproduce_reference.toml``: the earlier
    default, 600 episodes at the paper's constant rate (``--only reproduce_reference``)."""
    return bench_reproduce(seeds, preset="reproduce_reference")


BENCHMARKS: dict[str, Callable[..., list[Record]]] = {
    "rollout_ann": bench_rollout_ann,
    "batch_normalisation": bench_batch_normalisation,
    "rollout_lstm": bench_rollout_lstm,
    "compensator_inputs": bench_compensator_inputs,
    "train_episode": bench_train_episode,
    "train_seeds": bench_train_seeds,
    "reproduce": bench_reproduce,
    "reproduce_fast": bench_reproduce_fast,
    "reproduce_reference": bench_reproduce_reference,
}
#: run with ``--full`` only
FULL_ONLY: set[str] = {"reproduce", "reproduce_fast"}
#: run only when named (``--only``)
ON_REQUEST: set[str] = {"reproduce_reference", "compensator_inputs"}


def run_speed_benchmarks(
    names: list[str] | None = None, *, full: bool = False, progress: Callable[[str], None] | None = None
) -> list[Record]:
    """Run the named benchmarks (default: all but :data:`ON_REQUEST`, the :data:`FULL_ONLY` ones only
    with ``full``)."""
    chosen = names or [k for k in BENCHMARKS if k not in ON_REQUEST and (full or k not in FULL_ONLY)]
    unknown = [name for name in chosen if name not in BENCHMARKS]
    if unknown:  # before any benchmark runs
        raise ConfigError(f"unknown benchmark(s) {', '.join(map(repr, unknown))}; available: {', '.join(BENCHMARKS)}")
    out: list[Record] = []
    for name in chosen:
        if progress:
            progress(name)
        out.extend(BENCHMARKS[name]())
    return out
