"""Reference commands r(t) for the outputs y = C_p^T x_p.

The paper does not state r(t); its Figs 4, 7 and 11 show a 0.1 rad/s step on
the pitch rate at t = 1 s, which is the default (docs/method.md section 2).

Every command is an equinox module with ``__call__(t, t_mid=None) -> (s,)`` and
an ``amplitude`` (s,), the size used for the 2 % settling band of the metrics.

Discontinuities are resolved per integration step: the simulator passes the
step midpoint as ``t_mid``, and piecewise-constant commands decide their level
from it.  A step at a grid time therefore acts exactly at that grid point in every
solver stage (RK4 keeps its 4th order), while smooth custom commands use ``t``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import equinox as eqx
import jax
import numpy as np

from lstmac._errors import ConfigError, LstmacError
from lstmac._jax import Array, jnp
from lstmac.core.expressions import compile_expression
from lstmac.core.plant import numeric_array

__all__ = ["Reference", "Step", "SquareWave", "Doublet", "CustomReference"]


def _count(s: object) -> int:
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1:
        raise ConfigError(f"the number of reference outputs s must be a positive integer, got {s!r}")
    return int(s)


def _vec(name: str, value: float | Sequence[float], s: int) -> Array:
    arr = np.atleast_1d(numeric_array(f"reference {name}", value, ConfigError))
    if arr.shape == (1,) and s > 1:
        arr = np.repeat(arr, s)
    if arr.shape != (s,):
        raise ConfigError(f"reference {name} must be a number or a list of {s}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"reference {name} must be finite, got {arr.tolist()}")
    return jnp.asarray(arr)


def _time(name: str, value: float, *, positive: bool = False) -> Array:
    """A finite time (s): a NaN start time would never command anything."""
    arr = numeric_array(f"reference {name}", value, ConfigError)
    if arr.shape not in ((), (1,)):
        raise ConfigError(f"reference {name} must be one number (s), got shape {arr.shape}")
    t = float(arr.reshape(()))
    if not np.isfinite(t):
        raise ConfigError(f"reference {name} must be a finite time in s, got {t}")
    if positive and not t > 0:
        raise ConfigError(f"reference {name} must be positive, got {t}")
    return jnp.asarray(t)


class Reference(eqx.Module):
    """Base class of reference commands."""

    amplitude: Array

    def __call__(self, t: Array, t_mid: Array | None = None) -> Array:  # pragma: no cover - interface
        raise NotImplementedError

    def band_amplitude(self) -> np.ndarray:
        """The command size per output used for settling bands."""
        return np.abs(np.asarray(self.amplitude))


class Step(Reference):
    """``r = amplitude`` for ``t >= t_start``, else 0.

    Arguments:
        amplitude: step size per output (SI units). Default 0.1 (rad/s for b747).
        t_start: step time (s). Default 1.
        s: number of outputs.
    """

    t_start: Array

    def __init__(self, amplitude: float | Sequence[float] = 0.1, t_start: float = 1.0, s: int = 1) -> None:
        self.amplitude = _vec("amplitude", amplitude, _count(s))
        self.t_start = _time("t_start", t_start)

    def __call__(self, t: Array, t_mid: Array | None = None) -> Array:
        tm = t if t_mid is None else t_mid
        return jnp.where(tm >= self.t_start, self.amplitude, 0.0 * self.amplitude)


class SquareWave(Reference):
    """A square wave of ``+-amplitude`` with a period, starting (at +amplitude) at ``t_start``."""

    period: Array
    t_start: Array

    def __init__(
        self, amplitude: float | Sequence[float] = 0.1, period: float = 20.0, t_start: float = 1.0, s: int = 1
    ) -> None:
        self.amplitude = _vec("amplitude", amplitude, _count(s))
        self.period = _time("square-wave period", period, positive=True)
        self.t_start = _time("t_start", t_start)

    def __call__(self, t: Array, t_mid: Array | None = None) -> Array:
        tm = t if t_mid is None else t_mid
        phase = jnp.mod((tm - self.t_start) / self.period, 1.0)
        wave = jnp.where(phase < 0.5, self.amplitude, -self.amplitude)
        return jnp.where(tm >= self.t_start, wave, 0.0 * self.amplitude)


class Doublet(Reference):
    """``+amplitude`` on ``[t_start, t_start + width)``, ``-amplitude`` on the next ``width``, else 0."""

    t_start: Array
    width: Array

    def __init__(
        self, amplitude: float | Sequence[float] = 0.1, t_start: float = 1.0, width: float = 2.0, s: int = 1
    ) -> None:
        self.amplitude = _vec("amplitude", amplitude, _count(s))
        self.t_start = _time("t_start", t_start)
        self.width = _time("doublet width", width, positive=True)

    def __call__(self, t: Array, t_mid: Array | None = None) -> Array:
        tau = (t if t_mid is None else t_mid) - self.t_start
        up = (tau >= 0) & (tau < self.width)
        down = (tau >= self.width) & (tau < 2 * self.width)
        zero = 0.0 * self.amplitude
        return jnp.where(up, self.amplitude, jnp.where(down, -self.amplitude, zero))


class CustomReference(Reference):
    """A user-defined command: a jnp-traceable ``fn(t) -> (s,)`` or expression strings in ``t``.

    Arguments:
        fn: a callable of t, or one expression string per output (e.g. ``"0.1*sin(0.5*t)"``).
        s: number of outputs.
        amplitude: size for the settling band; by default the largest |r| on [0, duration]
            sampled at 1000 points of [0, 100] s.

    Raises:
        ConfigError: when ``fn`` cannot be evaluated, returns the wrong number of values,
            or is not finite at one of the sampled times (e.g. ``"log(t)"`` at t = 0).
    """

    fn: Callable[[Array], Array] = eqx.field(static=True)

    def __init__(
        self,
        fn: Callable[[Array], Array] | str | Sequence[str],
        s: int = 1,
        amplitude: float | Sequence[float] | None = None,
    ) -> None:
        s = _count(s)
        if isinstance(fn, str) or (isinstance(fn, Sequence) and all(isinstance(f, str) for f in fn)):
            sources = (fn,) if isinstance(fn, str) else tuple(fn)
            if len(sources) != s:
                raise ConfigError(f"custom reference needs {s} expression(s), got {len(sources)}")
            exprs = tuple(compile_expression(src, ("t",), f"reference output {i + 1}") for i, src in enumerate(sources))
            fn = _ExprRef(exprs)
        if not callable(fn):
            raise ConfigError(f"custom reference fn must be callable or expression strings, got {type(fn).__name__}")
        self.fn = fn
        # sampled on [0, 100] s: the size for the settling band, and a check that r is finite
        ts = np.linspace(0.0, 100.0, 1001)
        vals = _sample(fn, ts)
        if vals.ndim != 2 or vals.shape[1] != s:
            raise ConfigError(
                f"custom reference returns {vals.shape[1:] or 'a scalar'} values per time, the plant has {s} outputs"
            )
        bad = np.argwhere(~np.isfinite(vals))
        if bad.size:
            k, j = bad[0]
            raise ConfigError(
                f"custom reference output {j + 1} is not finite at t = {ts[k]:g} s "
                f"(r = {vals[k, j]}); the command must be finite on [0, 100] s"
            )
        if amplitude is None:
            amplitude = np.abs(vals).max(axis=0)
        self.amplitude = _vec("amplitude", amplitude, s)

    def __call__(self, t: Array, t_mid: Array | None = None) -> Array:
        return jnp.reshape(jnp.asarray(self.fn(t), dtype=jnp.float64), self.amplitude.shape) + 0.0 * t


def _sample(fn: Callable[[Array], Array], ts: np.ndarray) -> np.ndarray:
    """``fn`` at each time of ``ts`` as an array (len(ts), s); errors of a user callable as ConfigError."""
    try:
        vals = jax.vmap(lambda tk: jnp.reshape(jnp.asarray(fn(tk), dtype=jnp.float64), (-1,)))(jnp.asarray(ts))
        return np.asarray(vals)
    except LstmacError:
        raise
    except Exception as exc:  # a user callable: any failure is a configuration error
        raise ConfigError(
            f"custom reference fn cannot be evaluated (it must be a jnp-traceable function of t "
            f"returning (s,)): {type(exc).__name__}: {exc}"
        ) from None


class _ExprRef:
    def __init__(self, exprs: tuple) -> None:
        self.exprs = exprs

    def __call__(self, t: Array) -> Array:
        return jnp.stack([jnp.asarray(e(t=t), dtype=jnp.float64) + 0.0 * t for e in self.exprs])

    def __hash__(self) -> int:
        return hash(tuple(e.source for e in self.exprs))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _ExprRef) and [e.source for e in self.exprs] == [e.source for e in other.exprs]
