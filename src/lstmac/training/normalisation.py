"""LSTM input normalisation constants (paper Section III-B, eq 33; docs/method.md section 2).

The closed loop (baseline + ANN, LSTM not injected) is run ``z`` times (default
1000) on f_train scaled by ``k_f ~ U[0, 1]``; the per-component minimum and maximum
of the tracking error over all runs give

    e_norm_i = (e_i - e_min_i) / (e_max_i - e_min_i).

The runs are one batched rollout that keeps only the running extremes.  A compensator with other
inputs than the paper's (the residual, the state, the commanded and applied input) is normalised
the same way: the same runs carry it with k_lstm = 0 (its output adds exactly 0, so the loop is the
base law's alone) recording its raw input vector, whose per-component extremes give the constants
of every input but the flag.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import jnp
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
    #: the compensator's inputs when they are not the paper's, and the extremes of their normalised
    #: components in order (every input but the flag); () and None for the paper's (the error's)
    inputs: tuple[str, ...] = ()
    x_min: np.ndarray | None = None
    x_max: np.ndarray | None = None

    def __post_init__(self) -> None:
        for lo, hi, what in ((self.e_min, self.e_max, "error"), (self.x_min, self.x_max, "input")):
            if lo is None or hi is None:
                continue
            rng = np.asarray(hi) - np.asarray(lo)
            bad = [i for i, v in enumerate(rng) if not (np.isfinite(v) and v > 0)]
            if bad:
                raise ConfigError(
                    f"normalisation range {what} max - min is zero or not finite for {what} component(s) {bad}: "
                    f"min = {np.asarray(lo).tolist()}, max = {np.asarray(hi).tolist()}; "
                    f"the normalisation runs must excite every {what} component (is the uncertainty zero?)"
                )

    @property
    def input_constants(self) -> tuple[np.ndarray, np.ndarray]:
        """``(min, max)`` of the compensator's normalised inputs: the error's for the paper's inputs."""
        if self.x_min is None or self.x_max is None:
            return np.asarray(self.e_min), np.asarray(self.e_max)
        return np.asarray(self.x_min), np.asarray(self.x_max)

    def to_dict(self) -> dict:
        out = {
            "e_min": np.asarray(self.e_min).tolist(),
            "e_max": np.asarray(self.e_max).tolist(),
            "runs": self.runs,
            "seed": self.seed,
            "uncertainty": self.uncertainty,
        }
        if self.x_min is not None and self.x_max is not None:
            out.update(
                {
                    "inputs": list(self.inputs),
                    "x_min": np.asarray(self.x_min).tolist(),
                    "x_max": np.asarray(self.x_max).tolist(),
                }
            )
        return out

    @classmethod
    def from_dict(cls, data: dict) -> Normalisation:
        extra = "x_min" in data and "x_max" in data
        return cls(
            np.asarray(data["e_min"], float),
            np.asarray(data["e_max"], float),
            int(data["runs"]),
            int(data["seed"]),
            str(data["uncertainty"]),
            tuple(data.get("inputs", ())) if extra else (),
            np.asarray(data["x_min"], float) if extra else None,
            np.asarray(data["x_max"], float) if extra else None,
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
    probe: Compensator | None = None,
) -> Normalisation:
    """Run the normalisation workload and return the extremes of e (and of a compensator's inputs).

    Arguments:
        sim: a simulator with the baseline and the ANN only (no LSTM).
        uncertainty: f_train (its own scale is replaced by k_f).
        runs: the number z of runs (default 1000, paper).
        duration: seconds per run (default 60, the length of f_train).
        seed: seeds the k_f draws and the ANN initial weights of every run.
        scale_range: k_f ~ U[low, high] (default U[0, 1], paper).
        chunk: runs per batch (default all at once).
        probe: a compensator whose inputs are not the paper's: the runs carry it at k_lstm = 0
            recording its raw input, and the extremes of its normalised components are returned too.
    """
    if runs < 1:
        raise ConfigError(f"normalisation needs at least one run, got {runs}")
    if any(isinstance(comp, Compensator) for comp in sim.components):
        raise ConfigError(
            "normalisation runs must not include the compensator (it is not injected, docs/method.md section 2)"
        )
    extrema: tuple[str, ...] = ("e",)
    if probe is not None:
        probe = eqx.tree_at(lambda c: c.k_lstm, probe, jnp.asarray(0.0))
        if not probe.record_input:
            raise ConfigError("the normalisation's probe must record its input (record_input=True)")
        sim = Simulator(
            sim.design,
            [*sim.components, probe],
            actuator=sim.actuator,
            reference=sim.reference,
            dt=sim.dt,
            solver=sim.solver,
            sensors=sim.sensors,
            sampling=sim.sampling,
        )
        extrema = ("e", probe.input_name)
    rng = np.random.default_rng(seed)
    k_f = rng.uniform(scale_range[0], scale_range[1], runs)
    run_seeds = rng.integers(0, 2**31 - 1, runs)
    chunk = runs if chunk is None else int(chunk)
    lo, hi = None, None
    x_lo, x_hi = None, None
    for start in range(0, runs, chunk):
        sl = slice(start, min(start + chunk, runs))
        uncs = [uncertainty.with_scale(float(k)) for k in k_f[sl]]
        if len(uncs) == 1:
            uncs = uncs * 2  # keep the batched path (and its compiled code) for every chunk size
            seeds: Sequence[int] = [int(run_seeds[sl][0])] * 2
        else:
            seeds = [int(s) for s in run_seeds[sl]]
        _, ext = sim.rollout(uncs, duration=duration, seeds=seeds, record=(), extrema=extrema)
        c_lo, c_hi = ext["e_min"].min(axis=0), ext["e_max"].max(axis=0)
        lo = c_lo if lo is None else np.minimum(lo, c_lo)
        hi = c_hi if hi is None else np.maximum(hi, c_hi)
        if probe is not None:
            d_lo, d_hi = ext[f"{probe.input_name}_min"].min(axis=0), ext[f"{probe.input_name}_max"].max(axis=0)
            x_lo = d_lo if x_lo is None else np.minimum(x_lo, d_lo)
            x_hi = d_hi if x_hi is None else np.maximum(x_hi, d_hi)
    if probe is None:
        return Normalisation(np.asarray(lo), np.asarray(hi), runs, seed, uncertainty.name)
    keep = np.concatenate([np.full(w, name != "flag") for name, w in zip(probe.input_names, probe.widths)])
    return Normalisation(
        np.asarray(lo),
        np.asarray(hi),
        runs,
        seed,
        uncertainty.name,
        tuple(name for name in probe.input_names if name != "flag"),
        np.asarray(x_lo)[keep],
        np.asarray(x_hi)[keep],
    )
