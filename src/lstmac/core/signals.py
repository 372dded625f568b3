"""Signal names and roles shared by the loop, the results, the metrics and the plots.

The loop records :data:`LOOP_SIGNALS` in every rollout; each component adds its own
signals and declares their :class:`Role`.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping

__all__ = ["Role", "LOOP_SIGNALS", "control_parts", "estimates"]

#: Signals the loop itself records in every rollout (components add theirs).
LOOP_SIGNALS = ("t", "x", "x_m", "e", "r", "u_bl", "u_cmd", "u", "f", "f_hat", "rate_sat", "mag_sat", "segment")


class Role(str, enum.Enum):
    """What a signal of a component is."""

    CONTROL = "control"  #: summed into the commanded input
    ESTIMATE = "estimate"  #: an estimate of f, summed into ``f_hat``
    INTERNAL = "internal"  #: recorded only


def control_parts(roles: Mapping[str, Role]) -> tuple[str, ...]:
    """The parts of the commanded input: ``u_bl`` first, then every CONTROL signal."""
    return ("u_bl", *(name for name, role in roles.items() if role is Role.CONTROL))


def estimates(roles: Mapping[str, Role]) -> tuple[str, ...]:
    """The ESTIMATE signals (their sum is the loop's ``f_hat``)."""
    return tuple(name for name, role in roles.items() if role is Role.ESTIMATE)
