"""The three comparison settings: ideal, limits, and limits with lag, delay and noise ("real").

Every comparison of lstmac runs in each of them (docs/benchmark.md):

* ``ideal``: no actuator limits, perfect instantaneous measurement;
* ``limits``: the plant's magnitude and rate limits (b747: +17/-23 deg, +-37 deg/s);
* ``real``: the limits, plus a first-order actuator lag, a transport delay on the command
  and band-limited noise on the measured states (:class:`RealModel`).

The ``real`` defaults of each plant preset live here, with their sources:

b747 (elevator, short-period states alpha, q)
    lag 0.05 s: the elevator servo of Stevens, Lewis and Johnson, *Aircraft Control and
    Simulation*, 3rd ed., Wiley 2016 (the F-16 model's ``20.2 / (s + 20.2)`` actuator, the
    textbook's representative hydraulic surface servo; no B-747 servo data is public);
    delay 0.02 s on the command: two 10 ms frames of a digital flight control computer,
    a fifth of the 0.10 s that the flying-qualities specifications (MIL-F-8785C,
    MIL-HDBK-1797) allow as Level 1 equivalent time delay;
    noise: standard deviations 0.05 deg on alpha and 0.1 deg/s on q, 10 Hz bandwidth
    (our choice: the order of a vane and a rate gyro after anti-alias filtering; not from
    a datasheet).

wing-rock (aileron, roll states phi, p)
    lag 0.05 s, delay 0.02 s on the command, noise 0.1 deg on phi and 0.2 deg/s on p,
    10 Hz bandwidth: the same servo and frame assumptions (our choice; the wing-rock
    literature simulates without them).

Plants without an entry get the b747 lag and delay and no noise (a warning-free, stated
default: give ``[actuator] lag`` and ``[sensors]`` in a config for your own plant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from lstmac._errors import ConfigError
from lstmac.core.actuator import Actuator, IdealActuator, SaturatingActuator
from lstmac.core.plant import LinearPlant
from lstmac.core.sensors import Sensors

__all__ = ["SETTINGS", "Setting", "RealModel", "REAL_DEFAULTS", "real_model", "setting_models", "default_sampling"]

DEG = math.pi / 180.0

Setting = Literal["ideal", "limits", "real"]
#: the comparison settings, in order.
SETTINGS: tuple[str, ...] = ("ideal", "limits", "real")


@dataclass(frozen=True)
class RealModel:
    """Actuator lag, transport delay and sensor noise of the ``real`` setting (SI units)."""

    lag: float
    delay: float
    delay_on: Literal["measurement", "command"]
    noise_std: tuple[float, ...] | None
    bandwidth_hz: float = 10.0

    def sensors(self, n_p: int) -> Sensors:
        return Sensors(
            self.noise_std, bandwidth_hz=self.bandwidth_hz, delay=self.delay, delay_on=self.delay_on, n_p=n_p
        )

    def to_dict(self) -> dict:
        return {
            "lag": self.lag,
            "delay": self.delay,
            "delay_on": self.delay_on,
            "noise_std": None if self.noise_std is None else list(self.noise_std),
            "bandwidth_hz": self.bandwidth_hz,
        }


#: per plant preset (see the module docstring for the sources).
REAL_DEFAULTS: dict[str, RealModel] = {
    "b747": RealModel(lag=0.05, delay=0.02, delay_on="command", noise_std=(0.05 * DEG, 0.1 * DEG)),
    "wing-rock": RealModel(lag=0.05, delay=0.02, delay_on="command", noise_std=(0.1 * DEG, 0.2 * DEG)),
}


def real_model(plant: LinearPlant) -> RealModel:
    """The ``real`` setting's model of a plant (its preset's, else lag and delay without noise)."""
    found = REAL_DEFAULTS.get(plant.name)
    if found is not None and (found.noise_std is None or len(found.noise_std) == plant.n_p):
        return found
    return RealModel(lag=0.05, delay=0.02, delay_on="command", noise_std=None)


def default_sampling(setting: str | None) -> str:
    """When the controllers compute their command in a setting (``[simulation] sampling``): once per step
    (``"step"``: a digital flight computer, whose two 10 ms frames the command delay models) in ``real``,
    at every solver stage (``"stage"``, the continuous-time idealisation of the paper) otherwise."""
    return "step" if setting == "real" else "stage"


def setting_models(plant: LinearPlant, setting: str, *, dt: float = 0.01) -> tuple[Actuator, Sensors | None]:
    """The actuator and sensors of a comparison setting for a plant.

    Arguments:
        plant: the plant (its ``limits`` are used in ``limits`` and ``real``).
        setting: ``ideal``, ``limits`` or ``real``.
        dt: the simulation step (the delay must be a whole number of steps).

    Returns:
        ``(actuator, sensors)``; sensors is ``None`` unless ``real``.
    """
    if setting not in SETTINGS:
        raise ConfigError(f"unknown setting {setting!r}; choose one of {', '.join(SETTINGS)}")
    if setting == "ideal":
        return IdealActuator(), None
    if plant.limits is None:
        raise ConfigError(f"the {setting} setting needs actuator limits, and plant {plant.name!r} has none")
    if setting == "limits":
        return SaturatingActuator.from_limits(plant.limits), None
    model = real_model(plant)
    sensors = model.sensors(plant.n_p)
    sensors.delay_steps(dt)
    return SaturatingActuator.from_limits(plant.limits, lag=model.lag), sensors
