"""LSTM input normalisation constants (paper Section III-B, eq 33; docs/method.md section 2).

The closed loop (baseline + ANN, LSTM not injected) is run ``z`` times (default
1000) on f_train scaled by ``k_f ~ U[0, 1]``; the per-component minimum and maximum
of the tracking error over all runs give

    e_norm_i = (e_i - e_min_i) / (e_max_i - e_min_i).

The runs are one batched rollout that keeps only the running extremes.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from lstmac._errors import ConfigError
from lstmac.controllers.compensator import Compensator
from lstmac.core.simulator import Simulator
from lstmac.core.uncertainty import Uncertainty

__all__ = ["Normalisation", "normalisation_constants"]


@dataclass(frozen=True)
class Normalisation:
    """Per-component error extremes (SI units), and how they were obtained."""

    e_min: np.ndarray
    e_max: np.ndarray
    runs: int
    seed: int
    uncertainty: str

    def __post_init__(self) -> None:
        rng = np.asarray(self.e_max) - np.asarray(self.e_min)
        bad = [i for i, v in enumerate(rng) if not (np.isfinite(v) and v > 0)]
        if bad:
            raise ConfigError(
                f"normalisation range e_max - e_min is zero or not finite for error component(s) {bad}: "
                f"e_min = {np.asarray(self.e_min).tolist()}, e_max = {np.asarray(self.e_max).tolist()}; "
                "the normalisation runs must excite every error component (is the uncertainty zero?)"
            )

    def to_dict(self) -> dict:
        return {
            "e_min": np.asarray(self.e_min).tolist(),
            "e_max": np.asarray(self.e_max).tolist(),
            "runs": self.runs,
            "seed": self.seed,
            "uncertainty": self.uncertainty,
        }

    @classmethod
    def from_dict(cls, data: dict) -> Normalisation:
        return cls(
            np.asarray(data["e_min"], float),
            np.asarray(data["e_max"], float),
            int(data["runs"]),
            int(data["seed"]),
            str(data["uncertainty"]),
        )


def normalisation_constants(
    sim: Simulator,
    uncertainty: Uncertainty,
    *,
    runs: int = 1000,
    duration: float = 60.0,
    seed: int = 0,
    scale_range: tuple[float, float] = (0.0, 1.0),
    chunk: int | None = None,
) -> Normalisation:
    """Run the normalisation workload and return the extremes of e.

    Arguments:
        sim: a simulator with the baseline and the ANN only (no LSTM).
        uncertainty: f_train (its own scale is replaced by k_f).
        runs: the number z of runs (default 1000, paper).
        duration: seconds per run (default 60, the length of f_train).
        seed: seeds the k_f draws and the ANN initial weights of every run.
        scale_range: k_f ~ U[low, high] (default U[0, 1], paper).
        chunk: runs per batch (default all at once).
    """
    if runs < 1:
        raise ConfigError(f"normalisation needs at least one run, got {runs}")
    if any(isinstance(comp, Compensator) for comp in sim.components):
        raise ConfigError(
            "normalisation runs must not include the compensator (it is not injected, docs/method.md section 2)"
        )
    rng = np.random.default_rng(seed)
    k_f = rng.uniform(scale_range[0], scale_range[1], runs)
    run_seeds = rng.integers(0, 2**31 - 1, runs)
    chunk = runs if chunk is None else int(chunk)
    lo, hi = None, None
    for start in range(0, runs, chunk):
        sl = slice(start, min(start + chunk, runs))
        uncs = [uncertainty.with_scale(float(k)) for k in k_f[sl]]
        if len(uncs) == 1:
            uncs = uncs * 2  # keep the batched path (and its compiled code) for every chunk size
            seeds: Sequence[int] = [int(run_seeds[sl][0])] * 2
        else:
            seeds = [int(s) for s in run_seeds[sl]]
        _, ext = sim.rollout(uncs, duration=duration, seeds=seeds, record=(), extrema=("e",))
        c_lo, c_hi = ext["e_min"].min(axis=0), ext["e_max"].max(axis=0)
        lo = c_lo if lo is None else np.minimum(lo, c_lo)
        hi = c_hi if hi is None else np.maximum(hi, c_hi)
    return Normalisation(np.asarray(lo), np.asarray(hi), runs, seed, uncertainty.name)
