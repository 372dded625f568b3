"""The validation set of training: f_train at the validation scales and random schedules of
generic terms (f_test is never used)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from lstmac.config.training import TrainHyperparams
from lstmac.core.uncertainty import Segment, Uncertainty

__all__ = ["random_schedules", "validation_set"]

_TERMS = (
    "x1*x2",
    "exp(x2) - 1",
    "cos(x1) - 1",
    "x1*x2*sin(5*x1*x2)",
    "x2^2",
    "x1^2",
    "sin(x2)",
    "x2",
    "x1",
    "x1*x2*(x1 + x2)",
)


def random_schedules(
    count: int,
    *,
    seed: int,
    duration: float,
    state_names: Sequence[str] = ("alpha", "q"),
    gain: float = 2.0,
    min_len: float = 3.0,
    max_len: float = 9.0,
) -> list[Uncertainty]:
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


def validation_set(
    train_unc: Uncertainty, s: TrainHyperparams, *, seed: int, state_names: Sequence[str]
) -> list[Uncertainty]:
    """f_train at the validation scales plus random schedules (f_test is never used)."""
    uncs = [train_unc.with_scale(k) for k in s.val_scales]
    uncs += random_schedules(
        s.val_random, seed=10_000 + seed, duration=s.duration, state_names=state_names, gain=s.val_random_gain
    )
    return uncs
