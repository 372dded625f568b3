"""Unit conversion for display: lstmac computes in SI (radians); tables and plots show degrees."""

from __future__ import annotations

import math

__all__ = ["RAD2DEG", "is_angle", "display_unit"]

RAD2DEG = 180.0 / math.pi


def is_angle(unit: str) -> bool:
    """Whether a unit string is an angle (or angle rate) in radians: ``rad``, ``rad/s``."""
    return unit.startswith("rad")


def display_unit(unit: str) -> tuple[float, str]:
    """The factor and the unit to show a signal in: radians become degrees, others stay."""
    if is_angle(unit):
        return RAD2DEG, "deg" + unit[3:]
    return 1.0, unit
