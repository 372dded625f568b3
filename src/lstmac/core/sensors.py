"""Sensor and transport models between the plant and the controller (the "real" setting).

A :class:`Sensors` object is a strategy passed to the simulator (``sensors=...``).  The
default (``None``) is perfect, instantaneous measurement: every controller sees the true
state.  With a :class:`Sensors`:

* **band-limited noise** on the measured plant states: a first-order (Gauss-Markov)
  process per state, ``n_k = a n_{k-1} + sqrt(1 - a^2) sigma w_k`` with
  ``a = exp(-2 pi f_c dt)`` and ``w_k ~ N(0, 1)``: stationary standard deviation
  ``sigma`` and a -3 dB bandwidth ``f_c`` (the discrete form of white noise through a
  first-order filter).  ``n_0`` is drawn from the stationary law.  The noise is held over
  each step and is seeded: it comes from the run's PRNG key (``fold_in(key, 2**20)``),
  so the same seed gives the same noise;
* a **transport delay** of ``delay`` seconds (a whole number of steps), either on the
  measurement (the controllers see the plant state of ``delay`` seconds ago, sampled at
  the step starts and held over a step) or on the command (the actuator receives the
  command computed ``delay`` seconds ago, held over a step).  Before ``t = delay`` the
  delayed measurement is the initial state and the delayed command the initial actuator
  position.

What the controllers see is ``x_meas = [x_p + n; x_I]``: the baseline ``u_bl = -K x_meas``,
the error ``e = x_meas - x_m`` and every component's context use it.  The integrator
state ``x_I`` is the controller's own: it integrates the *measured* output minus the
command (``x_I' = r - C_p^T x_p,meas``), so noise and delay reach it as they would on
board.  ``e`` in a record is this measured error; the metrics use the true one, ``x - x_m``
(:func:`lstmac.core.metrics.tracking_error`).  The plant itself evolves with its true state and the true uncertainty.

The first-order actuator lag is part of the actuator (:class:`~lstmac.SaturatingActuator`
and :class:`~lstmac.IdealActuator`, ``lag=``), since it has a state of its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import equinox as eqx
import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp

__all__ = ["Sensors", "NOISE_KEY"]

#: fold_in constant that derives the noise key from a run's key.
NOISE_KEY = 2**20


class Sensors(eqx.Module):
    """Measurement noise and a transport delay (see the module docstring).

    Arguments:
        noise_std: standard deviation of the noise on each plant state (n_p,), SI units;
            zeros or ``None`` for none.
        bandwidth_hz: the noise's -3 dB bandwidth f_c (Hz).
        delay: transport delay (s), a whole number of simulation steps; 0 for none.
        delay_on: ``"measurement"`` or ``"command"``.
    """

    noise_std: Array
    noisy: bool = eqx.field(static=True)
    bandwidth_hz: float = eqx.field(static=True)
    delay: float = eqx.field(static=True)
    delay_on: str = eqx.field(static=True)

    def __init__(
        self,
        noise_std: float | Sequence[float] | None = None,
        *,
        bandwidth_hz: float = 10.0,
        delay: float = 0.0,
        delay_on: Literal["measurement", "command"] = "command",
        n_p: int | None = None,
    ) -> None:
        if n_p is not None and (isinstance(n_p, bool) or not isinstance(n_p, (int, np.integer)) or n_p < 1):
            raise ConfigError(f"Sensors n_p (the plant's state count) must be a positive integer, got {n_p!r:.40}")
        if noise_std is not None and (
            isinstance(noise_std, (bool, str, bytes))
            or (isinstance(noise_std, (list, tuple)) and any(isinstance(v, (bool, str, bytes)) for v in noise_std))
        ):
            raise ConfigError(f"sensor noise_std must be a number or one number per plant state, got {noise_std!r}")
        try:
            std = np.zeros(n_p or 1) if noise_std is None else np.atleast_1d(np.asarray(noise_std, dtype=float))
        except (TypeError, ValueError):
            raise ConfigError(
                f"sensor noise_std must be a number or one number per plant state, got {noise_std!r}"
            ) from None
        if n_p is not None and std.shape == (1,) and n_p > 1:
            std = np.repeat(std, n_p)
        if std.ndim != 1 or (n_p is not None and std.shape != (n_p,)):
            raise ConfigError(f"sensor noise_std needs one value per plant state ({n_p}), got shape {std.shape}")
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ConfigError(f"sensor noise_std must be finite and >= 0, got {std.tolist()}")
        for name, value in (("bandwidth_hz", bandwidth_hz), ("delay", delay)):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, float, np.floating, np.integer))
                or not math.isfinite(value)
            ):
                raise ConfigError(f"sensor {name} must be a finite number, got {value!r}")
        if bandwidth_hz <= 0:
            raise ConfigError(f"sensor bandwidth_hz must be positive, got {bandwidth_hz}")
        if delay < 0:
            raise ConfigError(f"the transport delay must be >= 0 s, got {delay}")
        if delay_on not in ("measurement", "command"):
            raise ConfigError(f"delay_on must be 'measurement' or 'command', got {delay_on!r}")
        self.noise_std = jnp.asarray(std)
        self.noisy = bool(np.any(std > 0))
        self.bandwidth_hz = float(bandwidth_hz)
        self.delay = float(delay)
        self.delay_on = str(delay_on)

    def check(self, n_p: int) -> None:
        """Refuse a noise vector that does not match the plant."""
        if self.noise_std.shape not in ((n_p,), (1,)):
            raise ConfigError(f"sensor noise_std has {self.noise_std.shape[0]} entries, the plant has {n_p} states")

    def delay_steps(self, dt: float) -> int:
        """The delay as a whole number of steps of ``dt``."""
        n = round(self.delay / dt)
        if abs(n * dt - self.delay) > 1e-9 * max(1.0, self.delay):
            raise ConfigError(f"the transport delay {self.delay} s is not a whole number of steps of dt = {dt} s")
        return int(n)

    def measurement_delay(self, dt: float) -> int:
        return self.delay_steps(dt) if self.delay_on == "measurement" else 0

    def command_delay(self, dt: float) -> int:
        return self.delay_steps(dt) if self.delay_on == "command" else 0

    def noise_factor(self, dt: float) -> float:
        """``a = exp(-2 pi f_c dt)`` of the Gauss-Markov noise."""
        return math.exp(-2.0 * math.pi * self.bandwidth_hz * dt)

    def first_noise(self, key: Array, n_p: int) -> Array:
        """``n_0`` from the stationary law."""
        return self.noise_std * jax.random.normal(jax.random.fold_in(key, 0), (n_p,))

    def next_noise(self, key: Array, k: Array, previous: Array, dt: float) -> Array:
        """``n_k`` from ``n_{k-1}`` (``k >= 1``)."""
        a = self.noise_factor(dt)
        w = jax.random.normal(jax.random.fold_in(key, k), previous.shape)
        return a * previous + math.sqrt(1.0 - a * a) * self.noise_std * w

    def summary(self) -> dict:
        return {
            "kind": "Sensors",
            "noise_std": np.asarray(self.noise_std).tolist(),
            "bandwidth_hz": self.bandwidth_hz,
            "delay": self.delay,
            "delay_on": self.delay_on,
        }
