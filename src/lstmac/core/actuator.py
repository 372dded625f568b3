"""Actuator models between the commanded input and the plant.

An actuator is a strategy object passed to the simulator (``actuator=...``).

* :class:`IdealActuator` (default): the plant receives the commanded u.
* :class:`SaturatingActuator`: magnitude and rate limits per input.

Either may add a first-order lag (``lag=tau`` seconds, the "real" setting): the plant then
receives the surface position ``delta`` with ``delta' = (a(t) - delta) / tau``, where
``a(t)`` is the limiter's output.  A first-order filter of a rate- and magnitude-limited
signal stays inside the same limits, so the limits and their flags keep their meaning;
``u`` in a record is then the surface position that the plant sees.

Rate limiting is a continuous-time limiter refreshed once per integration step:
with ``a_{k-1}`` the input applied at ``t_{k-1}``, the input applied at ``t_k``
is ``a_k = sat(clip(u_cmd(t_k), a_{k-1} - R dt, a_{k-1} + R dt))``, and inside the
step (RK4 stages at ``t_k + h``) the plant sees
``sat(clip(u_cmd(t_k + h), a_k - R h, a_k + R h))``.  So the applied input never
moves faster than R, and with infinite limits the model is exactly the ideal
actuator.  The sign of rate saturation (+1, -1, 0) and of magnitude saturation
are recorded at every step; the rate-informed LSTM reads the former.

The rate flag means that the rate clip binds (docs/method.md section 3): the applied input moved
by the full ``R dt``, inside the magnitude limits.  An input held at a magnitude limit
while the command lies beyond it is magnitude-saturated, not rate-saturated.

Gradients: a clip has zero derivative where it binds, so a loss differentiated through the loop
(``lstmac train --method differentiable``) would learn nothing from the moments the limits
matter.  ``surrogate`` changes the backward pass only, the forward values stay exact:
``"straight-through"`` passes the gradient through a clip as if it were not there (the limiter's
dependence on its previous output is then dropped), ``"smooth"`` takes the derivative of a
softened clip (softplus corners a twentieth of the interval wide), which keeps it.  The default,
``"exact"``, is the plain clip; evaluation always uses it.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac.core.plant import ActuatorLimits

__all__ = ["Actuator", "IdealActuator", "SaturatingActuator", "SURROGATES"]

#: the backward passes of a clip (see the module docstring)
SURROGATES = ("exact", "straight-through", "smooth")


@jax.custom_jvp
def _straight_through(x: Array, lo: Array, hi: Array) -> Array:
    return jnp.clip(x, lo, hi)


@_straight_through.defjvp
def _straight_through_jvp(primals: tuple, tangents: tuple) -> tuple:
    x, lo, hi = primals
    return jnp.clip(x, lo, hi), tangents[0]  # the value exact, the derivative 1 in x (0 in the bounds)


def clip(x: Array, lo: Array, hi: Array, surrogate: str = "exact") -> Array:
    """``clip(x, lo, hi)`` with the exact value and the backward pass of ``surrogate``."""
    exact = jnp.clip(x, lo, hi)
    if surrogate == "exact":
        return exact
    if surrogate == "straight-through":
        x, lo, hi = jnp.broadcast_arrays(x, lo, hi)
        return _straight_through(x, lo, hi)
    fin_lo, fin_hi = jnp.isfinite(lo), jnp.isfinite(hi)
    lo_s, hi_s = jnp.where(fin_lo, lo, 0.0), jnp.where(fin_hi, hi, 0.0)  # no inf reaches a derivative
    width = jnp.where(fin_lo & fin_hi, (hi_s - lo_s) / 20.0, 1.0)
    width = jnp.maximum(width, 1e-12)
    soft = jnp.where(fin_lo, lo_s + width * jax.nn.softplus((x - lo_s) / width), x)
    soft = jnp.where(fin_hi, hi_s - width * jax.nn.softplus((hi_s - soft) / width), soft)
    return jax.lax.stop_gradient(exact) + (soft - jax.lax.stop_gradient(soft))


def _check_lag(lag: float) -> float:
    if (
        isinstance(lag, bool)
        or not isinstance(lag, (int, float, np.floating, np.integer))
        or not np.isfinite(lag)
        or lag < 0
    ):
        raise ConfigError(f"the actuator lag must be a time constant >= 0 s, got {lag!r}")
    return float(lag)


class Actuator(eqx.Module):
    """Interface of actuator models.

    ``lag``: time constant (s) of a first-order lag after the limiter; 0 for none.
    """

    lag: float = eqx.field(static=True, default=0.0, kw_only=True)
    surrogate: str = eqx.field(static=True, default="exact", kw_only=True)

    def __check_init__(self) -> None:
        _check_lag(self.lag)
        if self.surrogate not in SURROGATES:
            raise ConfigError(
                f"the actuator's gradient surrogate must be one of {', '.join(SURROGATES)}, got {self.surrogate!r}"
            )

    def with_surrogate(self, surrogate: str) -> Actuator:
        """The same actuator, its clips differentiated with ``surrogate`` (forward values unchanged)."""
        if surrogate not in SURROGATES:
            raise ConfigError(
                f"the actuator's gradient surrogate must be one of {', '.join(SURROGATES)}, got {surrogate!r}"
            )
        out = copy.copy(self)
        object.__setattr__(out, "surrogate", surrogate)  # a static field
        return out

    def sample(self, u_cmd: Array, previous: Array, dt: float) -> tuple[Array, Array, Array]:
        """Input applied at a step start.

        Arguments:
            u_cmd: commanded input at t_k (m,).
            previous: input applied at t_{k-1} (m,).
            dt: step size.

        Returns:
            ``(applied, rate_flag, magnitude_flag)``; flags are -1, 0 or +1 per input.
        """
        raise NotImplementedError

    def stage(self, u_cmd: Array, anchor: Array, h: float) -> Array:
        """Input applied at ``t_k + h`` inside a step, given the applied input at t_k."""
        raise NotImplementedError

    def summary(self) -> dict:
        return {"kind": type(self).__name__, "lag": self.lag}


class IdealActuator(Actuator):
    """No limits: applied = commanded."""

    def sample(self, u_cmd: Array, previous: Array, dt: float) -> tuple[Array, Array, Array]:
        zero = jnp.zeros_like(u_cmd)
        return u_cmd, zero, zero

    def stage(self, u_cmd: Array, anchor: Array, h: float) -> Array:
        return u_cmd


def _limit_vec(name: str, value: float | Sequence[float] | None, m: int, default: float) -> Array:
    arr = np.full(m, default) if value is None else np.atleast_1d(np.asarray(value, dtype=float))
    if arr.shape == (1,) and m > 1:
        arr = np.repeat(arr, m)
    if arr.shape != (m,):
        raise ConfigError(f"actuator {name} needs one value per input ({m}), got shape {arr.shape}")
    if np.isnan(arr).any():
        raise ConfigError(f"actuator {name} contains NaN")
    return jnp.asarray(arr)


class SaturatingActuator(Actuator):
    """Magnitude limits ``[u_min, u_max]`` and a rate limit ``|du/dt| <= rate_max`` per input (SI).

    Arguments:
        u_min, u_max: magnitude limits (m,); ``None`` for none.
        rate_max: rate limit (m,), units per second; ``None`` for none.
        m: number of inputs.
        lag: time constant (s) of a first-order lag after the limiter; 0 for none.
    """

    u_min: Array
    u_max: Array
    rate_max: Array

    def __init__(
        self,
        u_min: float | Sequence[float] | None = None,
        u_max: float | Sequence[float] | None = None,
        rate_max: float | Sequence[float] | None = None,
        m: int = 1,
        lag: float = 0.0,
    ) -> None:
        self.lag = _check_lag(lag)
        self.u_min = _limit_vec("u_min", u_min, m, -np.inf)
        self.u_max = _limit_vec("u_max", u_max, m, np.inf)
        self.rate_max = _limit_vec("rate_max", rate_max, m, np.inf)
        if np.any(np.asarray(self.u_min) >= np.asarray(self.u_max)):
            raise ConfigError(
                f"actuator needs u_min < u_max, got {np.asarray(self.u_min)} and {np.asarray(self.u_max)}"
            )
        if np.any(np.asarray(self.rate_max) <= 0):
            raise ConfigError(f"actuator rate_max must be positive, got {np.asarray(self.rate_max)}")

    @classmethod
    def from_limits(cls, limits: ActuatorLimits, *, lag: float = 0.0) -> SaturatingActuator:
        """The actuator of a plant preset (e.g. the b747 elevator)."""
        return cls(limits.u_min, limits.u_max, limits.rate_max, m=limits.u_min.shape[0], lag=lag)

    def sample(self, u_cmd: Array, previous: Array, dt: float) -> tuple[Array, Array, Array]:
        lo = previous - self.rate_max * dt
        hi = previous + self.rate_max * dt
        # the rate clip binds only where its bound is itself inside the magnitude limits
        up = (u_cmd > hi) & (hi <= self.u_max)
        down = (u_cmd < lo) & (lo >= self.u_min)
        rate_flag = jnp.where(up, 1.0, jnp.where(down, -1.0, 0.0))
        limited = clip(u_cmd, lo, hi, self.surrogate)
        mag_flag = jnp.where(limited > self.u_max, 1.0, jnp.where(limited < self.u_min, -1.0, 0.0))
        return clip(limited, self.u_min, self.u_max, self.surrogate), rate_flag, mag_flag

    def stage(self, u_cmd: Array, anchor: Array, h: float) -> Array:
        limited = clip(u_cmd, anchor - self.rate_max * h, anchor + self.rate_max * h, self.surrogate)
        return clip(limited, self.u_min, self.u_max, self.surrogate)

    def summary(self) -> dict:
        return {
            "kind": "SaturatingActuator",
            "u_min": np.asarray(self.u_min).tolist(),
            "u_max": np.asarray(self.u_max).tolist(),
            "rate_max": np.asarray(self.rate_max).tolist(),
            "lag": self.lag,
        }
