"""Matched uncertainties f(x_p, t): piecewise-in-time schedules of state functions.

An :class:`Uncertainty` is a list of contiguous :class:`Segment` objects, each
active on ``[start, end)``, times a global ``scale``.  The last segment stays
active after its end.  Segment functions take ``(x_p, t)`` and return ``(m,)``;
they must be jnp-traceable.

Presets (docs/method.md section 2): ``paper-train`` (eq 38, 60 s), ``paper-test`` (eq 40,
110 s) and ``none``; for the ``wing-rock`` plant, ``wing-rock-train`` (60 s) and
``wing-rock-test`` (110 s), sudden changes of the wing-rock coefficients W
(docs/wing_rock.md).  The paper's defective pieces are read as docs/method.md fixes them:

* f_train on [45, 55) is ``-x1 x2 (2 tan(2 x1 x2) + x2^2)`` (balanced brackets);
* f_test on [60, 67) is ``0.1 |x2|^x1`` as written (the simulator stops with a
  clear error if it becomes non-finite);
* ``-0.1 sqrt(cos(x2)^2)`` is ``-0.1 |cos(x2)|``.

Inside the simulator a schedule is a table of distinct functions plus arrays
(segment start times, function index and gain per segment), so that runs with
different schedules can be stacked into one batch (runs sharing one schedule are
vectorised with ``vmap``; different schedules run one after the other with ``lax.map``,
so that each switch stays a real conditional).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac.core.expressions import compile_expression, expression_names
from lstmac.core.plant import WING_ROCK_L_DELTA, WING_ROCK_W, numeric_array

__all__ = [
    "ExpressionFunction",
    "Segment",
    "Uncertainty",
    "UNCERTAINTY_PRESETS",
    "get_uncertainty",
    "PAPER_TRAIN",
    "PAPER_TEST",
    "WING_ROCK_TRAIN",
    "WING_ROCK_TEST",
    "wing_rock_expression",
]

SegmentFn = Callable[[Array, Array], Array]


@dataclass(frozen=True)
class ExpressionFunction:
    """A segment function given by expression strings (one per input).

    Equal sources give equal (and equally hashed) functions, so JAX reuses compiled
    code for configs that repeat an expression.
    """

    sources: tuple[str, ...]
    state_names: tuple[str, ...]
    where: str = field(default="uncertainty expression", compare=False)

    def __post_init__(self) -> None:
        if isinstance(self.state_names, str) or not all(isinstance(n, str) for n in self.state_names):
            raise ConfigError(f"{self.where}: state_names must be a list of names, got {self.state_names!r:.60}")
        names = expression_names(self.state_names)
        for i, src in enumerate(self.sources):
            compile_expression(src, names, self._label(i))

    def _label(self, i: int) -> str:
        return self.where if len(self.sources) == 1 else f"{self.where}, input {i + 1}"

    def _check_state(self, x_p: Any) -> None:
        n = len(self.state_names)
        shape = tuple(getattr(x_p, "shape", ()))
        if not shape or shape[-1] < n:  # (JAX would clamp a missing index silently)
            raise ConfigError(
                f"{self.where}: the state needs at least {n} entries ({', '.join(self.state_names)}), got shape {shape}"
            )

    def __call__(self, x_p: Array, t: Array) -> Array:
        self._check_state(x_p)
        names = expression_names(self.state_names)
        env: dict[str, Array] = {"t": t}
        for i, name in enumerate(self.state_names):
            env[name] = x_p[i]
            env[f"x{i + 1}"] = x_p[i]
        outs = [compile_expression(src, names, self._label(i))(**env) for i, src in enumerate(self.sources)]
        return jnp.stack([jnp.asarray(o, dtype=jnp.float64) + 0.0 * t for o in outs])

    def numpy(self, x_p: np.ndarray, t: float) -> np.ndarray:
        """NumPy evaluation; ``x_p`` may carry leading batch axes (..., n_p). Returns (..., m)."""
        x_p = np.asarray(x_p, dtype=float)
        self._check_state(x_p)
        names = expression_names(self.state_names)
        env: dict[str, Any] = {"t": t}
        for i, name in enumerate(self.state_names):
            env[name] = x_p[..., i]
            env[f"x{i + 1}"] = x_p[..., i]
        outs = [
            np.asarray(compile_expression(src, names, self._label(i), "numpy")(**env), dtype=float)
            + np.zeros(x_p.shape[:-1])
            for i, src in enumerate(self.sources)
        ]
        return np.stack(outs, axis=-1)

    @property
    def label(self) -> str:
        return self.sources[0] if len(self.sources) == 1 else "[" + ", ".join(self.sources) + "]"


@dataclass(frozen=True)
class Segment:
    """One piece of a schedule: ``gain * fn(x_p, t)`` on ``[start, end)``.

    Arguments:
        start, end: the interval (s).
        fn: a jnp-traceable function of ``(x_p, t)`` returning ``(m,)`` (or a scalar when m = 1).
        label: a readable description (the expression for expression segments).
        gain: a constant factor.
    """

    start: float
    end: float
    fn: SegmentFn
    label: str = ""
    gain: float = 1.0


def _number(label: str, value: Any, *, finite: bool = False) -> float:
    """One real number (a time, a scale, a gain) or a ConfigError naming it."""
    if isinstance(value, (bool, str, bytes)) or value is None:
        raise ConfigError(f"{label} must be a number, got {value!r:.40}")
    try:
        out = float(value)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{label} must be a number, got {value!r:.40}") from None
    if math.isnan(out) or (finite and not math.isfinite(out)):
        raise ConfigError(f"{label} must be a finite number, got {out}")
    return out


def _zero(x_p: Array, t: Array) -> Array:
    return jnp.zeros((1,), dtype=jnp.float64) + 0.0 * t


class Uncertainty:
    """A piecewise-in-time matched uncertainty ``f(x_p, t) = scale * gain_i * fn_i(x_p, t)``.

    Arguments:
        segments: contiguous segments, the first starting at 0.
        scale: a global factor (the paper's 0.1 / 1 test scales, 0.2 / 2 training scales).
        name: a label (the preset name for presets).
        m: number of plant inputs (the output size of each segment function).

    Raises:
        ConfigError: when the segments are not sorted and contiguous from t = 0.
    """

    def __init__(
        self,
        segments: Sequence[Segment],
        *,
        scale: float = 1.0,
        name: str = "custom",
        m: int = 1,
        linear: np.ndarray | None = None,
    ) -> None:
        try:
            segs = tuple(segments)
        except TypeError:
            raise ConfigError(f"segments must be a list of Segment, got {type(segments).__name__}") from None
        if not segs:
            raise ConfigError("an uncertainty needs at least one segment")
        for i, seg in enumerate(segs):
            if not isinstance(seg, Segment):
                raise ConfigError(f"uncertainty segment {i} must be a Segment, got {type(seg).__name__}")
            start, end = (
                _number(f"uncertainty segment {i}: start", seg.start),
                _number(f"uncertainty segment {i}: end", seg.end),
            )
            if not math.isfinite(start):
                raise ConfigError(f"uncertainty segment {i}: start must be a finite time, got {start}")
            if math.isnan(end) or (end == math.inf and i + 1 < len(segs)) or end == -math.inf:
                raise ConfigError(
                    f"uncertainty segment {i}: end must be a finite time (inf only for the last segment), got {end}"
                )
            _number(f"uncertainty segment {i}: gain", seg.gain, finite=True)
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise ConfigError(f"the number of inputs m must be a positive integer, got {m!r}")
        scale = _number("uncertainty scale", scale)
        if abs(segs[0].start) > 1e-12:
            raise ConfigError(f"the first uncertainty segment must start at t = 0, got {segs[0].start}")
        for i, seg in enumerate(segs):
            if not callable(seg.fn):
                raise ConfigError(f"uncertainty segment {i}: fn is not callable")
            if not seg.end > seg.start:
                raise ConfigError(f"uncertainty segment {i}: end {seg.end} must exceed start {seg.start}")
            if i + 1 < len(segs) and abs(segs[i + 1].start - seg.end) > 1e-9:
                raise ConfigError(
                    f"uncertainty segments {i} and {i + 1} are not contiguous: "
                    f"[{seg.start}, {seg.end}) is followed by [{segs[i + 1].start}, {segs[i + 1].end})"
                )
        if not math.isfinite(scale):
            raise ConfigError(f"uncertainty scale must be finite, got {scale}")
        self.segments = segs
        self.scale = float(scale)
        self.name = name
        self.m = int(m)
        self.linear = None if linear is None else np.atleast_2d(numeric_array("K_u", linear, ConfigError))

    # --------------------------------------------------------------- builders
    @classmethod
    def from_expressions(
        cls,
        pieces: Sequence[tuple[float, float, str | Sequence[str]]],
        state_names: Sequence[str],
        *,
        m: int = 1,
        scale: float = 1.0,
        name: str = "custom",
    ) -> Uncertainty:
        """Build a schedule from ``(start, end, expression)`` triples.

        An expression may use the state names, ``x1..x_np`` and ``t``; for m > 1
        give a list of m expressions.
        """
        if isinstance(m, bool) or not isinstance(m, (int, np.integer)) or m < 1:
            raise ConfigError(f"the number of inputs m must be a positive integer, got {m!r}")
        if isinstance(state_names, str):
            raise ConfigError(f"state_names must be a list of names, got the string {state_names!r}")
        if isinstance(pieces, (str, bytes)):
            raise ConfigError(
                f"uncertainty pieces must be a list of (start, end, expression), got the string {pieces!r:.60}"
            )
        try:
            items = list(pieces)
        except TypeError:
            raise ConfigError(
                f"uncertainty pieces must be a list of (start, end, expression), got {type(pieces).__name__}"
            ) from None
        segs = []
        for i, piece in enumerate(items):
            if isinstance(piece, (str, bytes)) or not isinstance(piece, Sequence) or len(piece) != 3:
                raise ConfigError(f"uncertainty segment {i} must be (start, end, expression), got {piece!r:.80}")
            start, end, expr = piece
            start = _number(f"uncertainty segment {i}: start", start)
            end = _number(f"uncertainty segment {i}: end", end)
            if isinstance(expr, str):
                sources: tuple = (expr,)
            elif isinstance(expr, Sequence) and all(isinstance(e, str) for e in expr):
                sources = tuple(expr)
            else:
                raise ConfigError(
                    f"uncertainty segment {i}: the expression must be a string (or a list of "
                    f"{m} strings), got {expr!r:.60}"
                )
            if len(sources) != m:
                raise ConfigError(f"uncertainty segment {i}: expected {m} expression(s), got {len(sources)}")
            fn = ExpressionFunction(sources, tuple(state_names), where=f"uncertainty segment {i} [{start}, {end})")
            segs.append(Segment(float(start), float(end), fn, fn.label))
        return cls(segs, scale=scale, name=name, m=m)

    @classmethod
    def none(cls, m: int = 1) -> Uncertainty:
        """No uncertainty."""
        fn = _zero if m == 1 else (lambda x_p, t: jnp.zeros((m,), dtype=jnp.float64) + 0.0 * t)
        return cls([Segment(0.0, math.inf, fn, "0")], name="none", m=m)

    def with_scale(self, scale: float) -> Uncertainty:
        """The same schedule with another scale."""
        return Uncertainty(self.segments, scale=scale, name=self.name, m=self.m, linear=self.linear)

    def plus_linear(self, K_u: ArrayLike) -> Uncertainty:
        """Add a matched linear term: ``f(x_p, t) + K_u x_p`` (paper Remark 1).

        The linear part is not multiplied by ``scale``.  ``K_u`` has shape (m, n_p).
        """
        K = np.atleast_2d(numeric_array("K_u", K_u, ConfigError))
        if K.ndim != 2 or K.shape[0] != self.m:
            raise ConfigError(f"K_u must have {self.m} row(s) (one per input), got shape {K.shape}")
        if not np.all(np.isfinite(K)):
            raise ConfigError("K_u contains non-finite entries")
        total = K if self.linear is None else self.linear + K
        return Uncertainty(self.segments, scale=self.scale, name=self.name, m=self.m, linear=total)

    # ---------------------------------------------------------------- queries
    @property
    def starts(self) -> np.ndarray:
        return np.array([seg.start for seg in self.segments])

    @property
    def switch_times(self) -> np.ndarray:
        """Times at which the active segment changes (all starts after t = 0)."""
        return self.starts[1:]

    def segment_index(self, t: float) -> int:
        """Index of the segment active at time t (the last one after its end)."""
        return int(np.sum(t >= self.starts[1:]))

    def describe_segment(self, i: int) -> str:
        seg = self.segments[i]
        return f"segment {i} [{seg.start:g}, {seg.end:g}) s: {seg.label}"

    def __call__(self, x_p: Array, t: float) -> Array:
        """Evaluate f at a state and a (concrete) time, on the host."""
        seg = self.segments[self.segment_index(float(t))]
        x_p = jnp.asarray(x_p, dtype=jnp.float64)
        out = self.scale * seg.gain * jnp.reshape(seg.fn(x_p, jnp.asarray(t, dtype=jnp.float64)), (-1,))
        if self.linear is not None:
            out = out + jnp.asarray(self.linear) @ x_p
        return out

    def __repr__(self) -> str:
        return f"Uncertainty(name={self.name!r}, segments={len(self.segments)}, scale={self.scale})"

    def summary(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "scale": self.scale,
            "K_u": None if self.linear is None else self.linear.tolist(),
            "segments": [
                {"start": s.start, "end": (s.end if math.isfinite(s.end) else None), "expr": s.label, "gain": s.gain}
                for s in self.segments
            ],
        }


# --------------------------------------------------------------------- presets
# Paper eq 38 (f_train, 60 s), with docs/method.md's reading of the [45, 55) piece.
PAPER_TRAIN: tuple[tuple[float, float, str], ...] = (
    (0, 5, "0.1*x1*x2"),
    (5, 10, "exp(x2)"),
    (10, 15, "2*x1*x2"),
    (15, 20, "-0.1*cos(x1)"),
    (20, 25, "0.5*(x1*x2)"),
    (25, 30, "0.1*x1*x2"),
    (30, 35, "-x1*x2*(sin(5*x1*x2) + 5*sin(x2))"),
    (35, 45, "x1*x2*(3*sin(2*x1*x2) + 2*x1)"),
    (45, 55, "-x1*x2*(2*tan(2*x1*x2) + x2^2)"),
    (55, 60, "x1*x2*(x1 + x2)"),
)

# Paper eq 40 (f_test, 110 s); sqrt(cos(x2)^2) written as |cos(x2)|.
PAPER_TEST: tuple[tuple[float, float, str], ...] = (
    (0, 2, "0"),
    (2, 8, "-0.1*exp(x1*x2)"),
    (8, 12, "0.5*x2^2"),
    (12, 20, "0.05*exp(x1 + 2*x2)"),
    (20, 28, "-0.1*sin(0.05*x1*x2)"),
    (28, 34, "0.1*(x1^2 + x2^3)"),
    (34, 40, "-0.1*abs(cos(x2))"),
    (40, 49, "-0.2*sin(x1*x2)"),
    (49, 53, "0.1*(x1*x2)^2"),
    (53, 60, "0.5*x2"),
    (60, 67, "0.1*abs(x2)^x1"),
    (67, 79, "-0.5*sin(x2)"),
    (79, 86, "0.01*exp(x1)"),
    (86, 98, "-0.4*x1^2"),
    (98, 110, "0.2*x2^2"),
)

# Wing rock (docs/wing_rock.md): Delta(x) = W0 + W1 phi + W2 p + W3 |phi| p + W4 |p| p + W5 phi^3
# is a roll acceleration; the matched uncertainty in input units is f = Delta / L_delta.
_WR_TERMS = ("", "*phi", "*p", "*abs(phi)*p", "*abs(p)*p", "*phi^3")


def wing_rock_expression(coefficients: Sequence[float], l_delta: float = WING_ROCK_L_DELTA) -> str:
    """``f = Delta / L_delta`` as an expression of ``phi`` and ``p`` for coefficients W0..W5.

    >>> wing_rock_expression((0.8, 0.2314, 0.6918, -0.6245, 0.0095, 0.0214))
    '(0.8 + 0.2314*phi + 0.6918*p - 0.6245*abs(phi)*p + 0.0095*abs(p)*p + 0.0214*phi^3)/3'
    """
    if len(coefficients) != 6:
        raise ConfigError(f"wing-rock coefficients are W0..W5 (6 numbers), got {len(coefficients)}")
    parts: list[str] = []
    for c, term in zip(coefficients, _WR_TERMS):
        c = float(c)
        if c == 0.0:
            continue
        mag = f"{abs(c):.6g}"
        if not parts:
            parts.append(("-" if c < 0 else "") + mag + term)
        else:
            parts.append((" - " if c < 0 else " + ") + mag + term)
    if not parts:
        return "0"
    return f"({''.join(parts)})/{l_delta:g}"


def _w(*scales: float) -> tuple[float, ...]:
    """W* with each coefficient multiplied by its scale (rounded to 6 significant digits)."""
    return tuple(float(f"{k * w:.6g}") + 0.0 for k, w in zip(scales, WING_ROCK_W))  # + 0.0: no -0.0


def _all(k: float) -> tuple[float, ...]:
    return _w(*(k,) * 6)


_ZERO = (0.0,) * 6

#: wing-rock-train (60 s): coefficient sets W per segment.  Switch times 4, 9, 15, 19, 25, 34, 39, 46,
#: 55 s: none is a switch of wing-rock-test or a transition of the preset's command (1, 11, 21, ... s).
WING_ROCK_TRAIN_COEFFICIENTS: tuple[tuple[float, float, tuple[float, ...]], ...] = (
    (0, 4, _ZERO),  # no uncertainty
    (4, 9, _all(1.5)),  # 1.5 W*
    (9, 15, _all(-1.0)),  # -W* (every sign changed)
    (15, 19, _w(0, 0, 0, 2, 2, 2)),  # only the nonlinear terms, x2
    (19, 25, _all(0.5)),  # 0.5 W*
    (25, 34, _w(1, -1, -1, 1, 1, 1)),  # linear terms sign-changed (roll damping and stiffness)
    (34, 39, _w(-1, 1, 1, 0, 0, 0)),  # bias sign-changed, no nonlinear terms
    (39, 46, _all(2.0)),  # 2 W*
    (46, 55, _w(0, 1, 1, -1, -1, -1)),  # no bias, nonlinear terms sign-changed
    (55, 60, _all(-0.5)),  # -0.5 W*
)

#: wing-rock-test (110 s): coefficient sets W per segment, none equal to a wing-rock-train set except
#: the zero segments.  Switch times 3, 7, 13, 17, 24, 28, 36, 43, 48, 57, 63, 69, 77, 84, 93, 99 s.
WING_ROCK_TEST_COEFFICIENTS: tuple[tuple[float, float, tuple[float, ...]], ...] = (
    (0, 3, _ZERO),  # no uncertainty
    (3, 7, _all(1.0)),  # the nominal W*
    (7, 13, _all(1.75)),  # 1.75 W*
    (13, 17, _w(0, 0, 0, 3, 3, 3)),  # only the nonlinear terms, x3
    (17, 24, _all(-1.5)),  # -1.5 W*
    (24, 28, _all(0.25)),  # 0.25 W*
    (28, 36, _w(-1, 1, 1, 1, 1, 1)),  # bias sign-changed
    (36, 43, _all(-2.0)),  # -2 W*
    (43, 48, _ZERO),  # the uncertainty vanishes
    (48, 57, _w(1, 1, 1, -1, -1, -1)),  # nonlinear terms sign-changed
    (57, 63, _all(1.25)),  # 1.25 W*
    (63, 69, _w(0, 2, 2, 0, 0, 0)),  # only the linear terms, x2 (negative damping 2 W2)
    (69, 77, _all(-0.75)),  # -0.75 W*
    (77, 84, _w(1, -1, -1, 2, 2, 2)),  # linear sign-changed, nonlinear x2
    (84, 93, _all(0.75)),  # 0.75 W*
    (93, 99, _w(-1, -1, 1, 1, 1, 1)),  # bias and roll stiffness sign-changed
    (99, 110, _all(1.0)),  # back to the nominal W*
)

WING_ROCK_TRAIN: tuple[tuple[float, float, str], ...] = tuple(
    (a, b, wing_rock_expression(w)) for a, b, w in WING_ROCK_TRAIN_COEFFICIENTS
)
WING_ROCK_TEST: tuple[tuple[float, float, str], ...] = tuple(
    (a, b, wing_rock_expression(w)) for a, b, w in WING_ROCK_TEST_COEFFICIENTS
)

UNCERTAINTY_PRESETS = ("paper-train", "paper-test", "wing-rock-train", "wing-rock-test", "none")

#: the states the wing-rock presets' expressions name
WING_ROCK_STATES = ("phi", "p")


def get_uncertainty(
    name: str, state_names: Sequence[str] | None = None, *, scale: float = 1.0, m: int = 1
) -> Uncertainty:
    """A preset schedule by name: ``paper-train``, ``paper-test``, ``wing-rock-train``,
    ``wing-rock-test`` or ``none``.

    The paper presets use ``x1``, ``x2`` and need a plant with at least two states
    and one input.  The wing-rock presets name the states ``phi`` and ``p`` and divide the
    roll acceleration Delta by L_delta = 3: they are meant for the ``wing-rock`` plant and need
    a plant with states named ``phi`` and ``p`` and one input.  ``state_names`` defaults to
    the preset's own plant (``alpha, q`` for the paper presets, ``phi, p`` for wing rock).
    """
    if not isinstance(name, str):
        raise ConfigError(f"an uncertainty preset name must be a string, got {type(name).__name__}")
    wing = name in ("wing-rock-train", "wing-rock-test")
    if state_names is None:
        state_names = WING_ROCK_STATES if wing else ("alpha", "q")
    if name == "none":
        return Uncertainty.none(m).with_scale(scale)
    table = {
        "paper-train": PAPER_TRAIN,
        "paper-test": PAPER_TEST,
        "wing-rock-train": WING_ROCK_TRAIN,
        "wing-rock-test": WING_ROCK_TEST,
    }.get(name)
    if table is None:
        raise ConfigError(f"unknown uncertainty preset {name!r}; available: {list(UNCERTAINTY_PRESETS)}")
    if wing:
        names = tuple(state_names) if not isinstance(state_names, str) else (state_names,)
        missing = [n for n in WING_ROCK_STATES if n not in names]
        if missing or m != 1:
            gap = f" (missing {', '.join(missing)})" if missing else ""
            raise ConfigError(
                f"the {name} preset needs a plant with states named phi and p and 1 input (the "
                f"wing-rock plant); got states {list(names)} and {m} input(s){gap}"
            )
        return Uncertainty.from_expressions(table, state_names, m=m, scale=scale, name=name)
    if len(state_names) < 2 or m != 1:
        raise ConfigError(f"the {name} preset needs a plant with >= 2 states and 1 input (x1, x2, scalar u)")
    return Uncertainty.from_expressions(table, state_names, m=m, scale=scale, name=name)
