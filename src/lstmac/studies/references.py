"""The references' certificates: how far any causal controller could lower each peak.

:func:`peak_certificates` takes a run (the ``mpc`` reference's, or any controller's) and, from
its state at each switch of the uncertainty, computes the exact minimum of the following peak of
``|e_y|`` over the segment, knowing that f persists until the next switch (it does): the peak
form of :func:`lstmac.controllers._trajopt.optimal_inputs` (an epigraph linear program per
iteration, through the loop's own step, with the actuator's limits and the commands already
sent).  No controller that reaches the switch in that state can do better on that segment; a
controller whose peak equals its certificate is optimal there.  ``benchmarks/references.py``
runs the references and their certificates on the benchmark's schedules.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._errors import ConfigError
from .._jax import jnp
from ..controllers._base import LoopModel
from ..controllers._prediction import PerfectModel
from ..controllers._trajopt import optimal_inputs, schedule_of
from ..simulator import Simulator
from ..units import RAD2DEG

__all__ = ["PeakCertificate", "peak_certificates"]


@dataclass
class PeakCertificate:
    """One segment: the run's peak of ``|e_y|`` and the least peak any input could give from its state
    at the segment's start (display units)."""

    segment: int
    start: float
    end: float
    label: str
    peak: float
    minimum: float
    seconds: float

    @property
    def ratio(self) -> float:
        return self.peak / self.minimum if self.minimum > 0 else float("inf")


def peak_certificates(simulator: Simulator, uncertainty: Any, records: Mapping[str, np.ndarray], *,
                      duration: float, iterations: int = 30, skip_below: float = 0.02,
                      output_unit: str | None = None,
                      laws: tuple[str, ...] = ("held", "canceller")) -> list[PeakCertificate]:
    """The least peak of ``|e_y|`` after each switch, from the state that a run reached there.

    Arguments:
        simulator: the simulator of the run (its loop: design, actuator, sensors, command, dt).
        uncertainty: the run's schedule.
        records: the run's records (``x``, ``x_m``, ``u``; ``u_cmd`` under a command delay).
        duration: the run's length (s).
        iterations: the cap of the optimiser's iterations per segment.
        skip_below: a segment whose peak is below this fraction of the run's peak is not certified
            (round-off, or the command step before the first switch, which a causal controller
            does not see coming).
        output_unit: the output's unit, for the conversion to degrees (default: the plant's).
        laws: the input families searched, the least peak kept (as for the clairvoyant):
            ``held`` (one command per step, held), ``canceller`` (an offset held over each step on the
            canceller's law, evaluated at every solver stage: where the limits barely bind, no held
            command matches it), ``baseline`` (an offset over ``-K x``).  Under a command delay only
            ``held`` is searched.

    Returns:
        One :class:`PeakCertificate` per segment that starts inside the run.
    """
    if simulator.sensors is not None and simulator.sensors.delay and simulator.sensors.delay_on == "measurement":
        raise ConfigError("peak certificates model a command delay, not a measurement delay")
    bad = [law for law in laws if law not in ("held", "baseline", "canceller")]
    if bad or not laws:
        raise ConfigError(f"peak_certificates laws must be among 'held', 'baseline', 'canceller', got {list(laws)}")
    for name in ("x", "x_m", "u"):
        if name not in records:
            raise ConfigError(f"peak_certificates needs the recorded signal {name!r}")
    design, dt = simulator.design, simulator.dt
    pl = design.plant
    unit = output_unit or pl.state_units[int(np.argmax(np.abs(pl.C_p[:, 0])))]
    conv = RAD2DEG if unit.startswith("rad") else 1.0
    model = LoopModel(design, simulator.actuator, simulator.reference, simulator.solver, simulator.sensors, dt,
                      simulator.sampling)
    perfect = PerfectModel.of(model)
    act = simulator.actuator
    lag = bool(act.lag)
    delay = 0 if simulator.sensors is None else simulator.sensors.command_delay(dt)
    if lag:
        raise ConfigError("peak certificates need the limiter's output at the switch, which a lagged actuator does "
                          "not record: certify in the ideal or limits setting")
    if delay and "u_cmd" not in records:
        raise ConfigError("under a command delay the certificate needs the recorded commands 'u_cmd'")
    x, x_m, u = (np.asarray(records[k]) for k in ("x", "x_m", "u"))
    e = (x - x_m)[:, : pl.n_p] @ pl.C_p[:, 0] * conv
    n_total = int(round(duration / dt))
    starts = [float(s.start) for s in uncertainty.segments]
    floor = skip_below * float(np.max(np.abs(e[: n_total + 1])))
    out = []
    for i, seg in enumerate(uncertainty.segments):
        k0 = int(round(starts[i] / dt))
        if k0 >= n_total:
            break
        k1 = min(n_total, int(round(starts[i + 1] / dt)) if i + 1 < len(starts) else n_total)
        peak = float(np.max(np.abs(e[k0:k1 + 1])))
        if peak < floor or k1 <= k0:
            continue
        t0 = time.perf_counter()
        n = k1 - k0
        a_prev = u[k0 - 1] if k0 > 0 else np.zeros(pl.m)
        # a start the limits allow: the run's own inputs (commands already sent stay as they were)
        a_init = u[k0:k1].copy()
        sent = np.asarray(records["u_cmd"])[max(0, k0 - delay):k0][:n] if delay else np.zeros((0, pl.m))
        sched = schedule_of(uncertainty, n, dt, k0=k0)
        least = np.inf
        for law in laws:
            if law != "held" and delay:
                continue
            stage = law != "held"
            _, info = optimal_inputs(perfect, sched, (x[k0], x_m[k0], u[k0]), jnp.asarray(a_prev), k0=k0,
                                     n_steps=n, a_init=a_init, fixed=() if stage else sent, objective="peak",
                                     iterations=iterations, feedback=np.asarray(design.K) if stage else None,
                                     cancel=law == "canceller", v_init=np.zeros((n, pl.m)) if stage else None)
            least = min(least, float(info["value"]))
        out.append(PeakCertificate(i, starts[i], k1 * dt, seg.label, peak, least * conv, time.perf_counter() - t0))
    return out
