"""A seeded generator of random uncertainty schedules, for any plant (the Monte Carlo benchmark).

A schedule is piecewise in time, like the paper's f_train and f_test: it starts with
``f = 0`` for ``[0, t_1)`` (``t_1 ~ U(2, 5)`` s), and after that every segment lasts
``U(min_len, max_len)`` seconds (default 2 to 12 s, the range of f_test's segments; the
last one is cut at the duration, or absorbs a remainder under ``min_len / 2``) and
holds one function ``g * phi(x_p)`` drawn from the families below, with a random sign and
a random size.  The families, over the plant's state names ``s_i`` (all of them for
``n_p <= 4``; for larger plants the pairs are limited to neighbours ``(i, i + 1)``):

=============  ======================  ================================================
family         phi                     like paper-test's
=============  ======================  ================================================
bias           1                       a trim offset
linear         s_i                     0.5*x2
square         s_i^2                   0.5*x2^2, -0.4*x1^2
cubic          s_i^3                   0.1*(x1^2 + x2^3)
product        s_i*s_j                 0.1*(x1*x2)^2, the paper-train pieces
abs-product    abs(s_i)*s_j            wing rock's abs(phi)*p
sine           sin(3*s_i/a_i)          -0.5*sin(x2)
exp            exp(s_i/a_i) - 1        0.01*exp(x1), -0.1*exp(x1*x2)
tanh-product   tanh(s_i*s_j/(a_i a_j)) -0.2*sin(x1*x2)
=============  ======================  ================================================

``a_i`` is the typical size of state ``i``: the peak of ``|x_m,i|`` of the reference model's
response to the plant's command over 20 s (at least 1e-3).  The size of a segment is the
value of ``|g phi|`` with every state at its typical size (for the sine family, its
amplitude ``|g|``): it is drawn log-uniformly from
``[size_min, size_max] * u_typ``, where ``u_typ`` is the peak of the baseline's
``|K x_m|`` in that same response (the control the command needs).  The defaults, 0.03 to
0.4, span paper-test x 1 on the b747: the sizes of its pieces at the typical state are 0.001
to 0.40 u_typ, nine of its fourteen pieces lie between 0.02 and 0.40.

Seeds: schedule ``i`` of generator seed ``S`` and split ``test`` comes from
``numpy.random.SeedSequence([S, 1, i])`` (split ``train`` uses ``[S, 0, i]``), so the
benchmark's test schedules never coincide with any training draw.  lstmac itself trains
and tunes on the paper's fixed schedules only (paper-train, wing-rock-train) and never
draws from the generator, so the benchmark is out of sample for every learned controller.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import scipy.linalg as sla

from lstmac._errors import ConfigError
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.budget import check_steps
from lstmac.core.reference import Reference
from lstmac.core.uncertainty import ExpressionFunction, Segment, Uncertainty

__all__ = ["ScheduleGenerator", "FAMILIES", "typical_sizes"]

#: the families of state functions (see the module docstring).
FAMILIES: tuple[str, ...] = (
    "bias",
    "linear",
    "square",
    "cubic",
    "product",
    "abs-product",
    "sine",
    "exp",
    "tanh-product",
)

SPLITS = {"train": 0, "test": 1}


def typical_sizes(
    design: ClosedLoopDesign, reference: Reference, *, dt: float = 0.01, horizon: float = 20.0
) -> tuple[np.ndarray, float]:
    """``(a, u_typ)``: peak ``|x_m,i|`` per plant state and peak ``|K x_m|`` of the reference response."""

    n, s = design.A_m.shape[0], design.B_m.shape[1]
    M = np.zeros((n + s, n + s))
    M[:n, :n], M[:n, n:] = design.A_m, design.B_m
    E = sla.expm(M * dt)
    x = np.zeros(n)
    peak_x, peak_u = np.zeros(n), 0.0

    for k in range(int(round(horizon / dt))):
        r = np.asarray(reference(jnp.asarray(k * dt), jnp.asarray((k + 0.5) * dt)), dtype=float)
        z = E @ np.concatenate([x, r])
        x = z[:n]
        peak_x = np.maximum(peak_x, np.abs(x))
        peak_u = max(peak_u, float(np.max(np.abs(design.K @ x))))
    n_p = design.plant.n_p
    return np.maximum(peak_x[:n_p], 1e-3), max(peak_u, 1e-3)


def _pairs(n: int) -> list[tuple[int, int]]:
    if n <= 4:
        return [(i, j) for i in range(n) for j in range(n) if i != j]
    return [(i, i + 1) for i in range(n - 1)]


def _family_exprs(family: str, names: Sequence[str], a: np.ndarray) -> list[str]:
    n = len(names)
    if family == "bias":
        return ["1"]
    if family == "linear":
        return list(names)
    if family == "square":
        return [f"{s}^2" for s in names]
    if family == "cubic":
        return [f"{s}^3" for s in names]
    if family == "product":
        return [f"{names[i]}*{names[j]}" for i, j in _pairs(n) if i < j]
    if family == "abs-product":
        return [f"abs({names[i]})*{names[j]}" for i, j in _pairs(n)]
    if family == "sine":
        return [f"sin({3.0 / a[i]:.6g}*{s})" for i, s in enumerate(names)]
    if family == "exp":
        return [f"exp({1.0 / a[i]:.6g}*{s}) - 1" for i, s in enumerate(names)]
    if family == "tanh-product":
        return [f"tanh({1.0 / (a[i] * a[j]):.6g}*{names[i]}*{names[j]})" for i, j in _pairs(n) if i < j]
    raise ConfigError(f"unknown family {family!r}; families: {', '.join(FAMILIES)}")


@dataclass
class ScheduleGenerator:
    """Random schedules for one plant (see the module docstring).

    Arguments:
        design: the closed-loop design (state names, reference model, K).
        reference: the command (sets the typical sizes).
        duration: length of each schedule (s).
        min_len, max_len: segment lengths (s).
        size_min, size_max: segment sizes, in units of ``u_typ``.
        families: the families to draw from (default all).
    """

    design: ClosedLoopDesign
    reference: Reference
    duration: float = 60.0
    min_len: float = 2.0
    max_len: float = 12.0
    size_min: float = 0.03
    size_max: float = 0.4
    families: tuple[str, ...] = FAMILIES

    def __post_init__(self) -> None:
        if self.design.plant.m != 1:
            raise ConfigError("the schedule generator draws one function per segment: it needs a plant with one input")
        if not (0 < self.min_len <= self.max_len) or not (0 < self.size_min <= self.size_max):
            raise ConfigError("the generator needs 0 < min_len <= max_len and 0 < size_min <= size_max")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(f"the schedule duration must be positive, got {self.duration}")
        for fam in self.families:
            if fam not in FAMILIES:
                raise ConfigError(f"unknown family {fam!r}; families: {', '.join(FAMILIES)}")
        names = tuple(self.design.plant.state_names)
        self.typical, self.u_typ = typical_sizes(self.design, self.reference)
        # one ExpressionFunction per expression, shared by every schedule (one function table)
        self._table: dict[str, list[tuple[str, ExpressionFunction, float]]] = {}
        for fam in self.families:
            entries = []
            for expr in _family_exprs(fam, names, self.typical):
                fn = ExpressionFunction((expr,), names, where=f"generator family {fam}")
                typical = abs(float(np.asarray(fn.numpy(self.typical, 0.0)).reshape(-1)[0]))
                if fam == "sine":  # sin(3) is near a zero: a sine's size is its amplitude
                    typical = 1.0
                if typical > 1e-12:
                    entries.append((expr, fn, typical))
            if entries:
                self._table[fam] = entries
        self._zero = ExpressionFunction(("0",), names, where="generator")

    def schedule(self, index: int, *, seed: int = 0, split: str = "test") -> Uncertainty:
        """Schedule ``index`` of a seed and split (``train`` or ``test``)."""
        if split not in SPLITS:
            raise ConfigError(f"split must be train or test, got {split!r}")
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), SPLITS[split], int(index)]))
        t1 = min(float(rng.uniform(2.0, 5.0)), self.duration)
        segs = [Segment(0.0, t1, self._zero, "0")]
        fams = sorted(self._table)
        t = t1
        while t < self.duration - 1e-9:
            end = min(t + float(rng.uniform(self.min_len, self.max_len)), self.duration)
            if self.duration - end < self.min_len / 2:
                end = self.duration
            fam = fams[int(rng.integers(len(fams)))]
            expr, fn, typical = self._table[fam][int(rng.integers(len(self._table[fam])))]
            size = math.exp(rng.uniform(math.log(self.size_min), math.log(self.size_max))) * self.u_typ
            gain = float(rng.choice([-1.0, 1.0])) * size / typical
            segs.append(Segment(t, end, fn, f"{gain:+.4g}*({expr})", gain))
            t = end
        segs[-1] = Segment(segs[-1].start, math.inf, segs[-1].fn, segs[-1].label, segs[-1].gain)
        return Uncertainty(segs, name=f"random-{split}-{seed}-{index}", m=1)

    def schedules(self, n: int, *, seed: int = 0, split: str = "test") -> list[Uncertainty]:
        """``n`` schedules (indices 0..n-1) of a seed and split."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError(f"the number of schedules must be a positive integer, got {n!r}")
        segments = int(n) * (self.duration / self.min_len + 1)
        check_steps(
            segments,
            f"the number of schedules {n} x up to {self.duration / self.min_len + 1:.0f} segments each",
            hint="draw fewer schedules",
        )
        return [self.schedule(i, seed=seed, split=split) for i in range(int(n))]
