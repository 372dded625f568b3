"""Benchmarks behind ``lstmac bench`` (and ``benchmarks/run.py``).

Each record is ``{"name", "value", "unit", "numpy_ratio"}``; ``numpy_ratio`` is the
time of a plain NumPy loop of the same model, measured in the same run, divided
by lstmac's time (``null`` where there is no NumPy counterpart).  Times are the
best of several repeats after compilation; compile times are reported separately.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ._jax import jax
from ._numpy_reference import numpy_ann_rollout
from .baseline import ClosedLoopDesign
from .controllers import AdaptiveNN
from .simulator import Simulator
from .uncertainty import get_uncertainty

__all__ = ["run_benchmarks", "BENCHMARKS"]

Record = dict[str, Any]


def _best(fn: Callable[[], Any], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_rollout_ann(repeats: int = 7, numpy_steps: int = 1500) -> list[Record]:
    """b747 ANN only, paper-test, 110 s at dt = 0.01, every signal recorded."""
    design = ClosedLoopDesign.from_plant("b747")
    sim = Simulator(design, [AdaptiveNN(design)])
    unc = get_uncertainty("paper-test")
    duration = 110.0
    n = round(duration / sim.dt) + 1
    t0 = time.perf_counter()
    sim.rollout(unc, duration=duration, seeds=[0])
    first = time.perf_counter() - t0
    best = _best(lambda: sim.rollout(unc, duration=duration, seeds=[0]), repeats)
    compile_s = max(first - best, 0.0)
    us = best / n * 1e6
    V0 = np.asarray(sim.init_states(jax.random.PRNGKey(0))[0][0][1])
    t0 = time.perf_counter()
    numpy_ann_rollout(design, unc, V0, n_steps=numpy_steps - 1, dt=sim.dt)
    us_np = (time.perf_counter() - t0) / numpy_steps * 1e6
    return [
        {"name": "rollout_ann_us_per_step", "value": us, "unit": "us/step", "numpy_ratio": us_np / us},
        {"name": "rollout_ann_compile_s", "value": compile_s, "unit": "s", "numpy_ratio": None},
        {"name": "rollout_ann_numpy_us_per_step", "value": us_np, "unit": "us/step", "numpy_ratio": 1.0},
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
        {"name": "batch1000_normalisation_compile_s", "value": max(first - best, 0.0), "unit": "s", "numpy_ratio": None},
        {"name": "batch1000_rollouts_per_s", "value": runs / best, "unit": "rollouts/s", "numpy_ratio": np_s / best},
    ]


BENCHMARKS: dict[str, Callable[..., list[Record]]] = {
    "rollout_ann": bench_rollout_ann,
    "batch_normalisation": bench_batch_normalisation,
}
FULL_ONLY: set[str] = set()


def run_benchmarks(names: list[str] | None = None, *, full: bool = False,
                   progress: Callable[[str], None] | None = None) -> list[Record]:
    """Run the named benchmarks (default: all, the ``--full`` ones only with ``full``)."""
    chosen = names or [k for k in BENCHMARKS if full or k not in FULL_ONLY]
    out: list[Record] = []
    for name in chosen:
        if name not in BENCHMARKS:
            raise KeyError(f"unknown benchmark {name!r}; available: {sorted(BENCHMARKS)}")
        if progress:
            progress(name)
        out.extend(BENCHMARKS[name]())
    return out
