"""The bounds' certificates: how far any causal controller could lower each peak.

:func:`peak_certificates` takes a run (the ``mpc`` reference's, or any controller's) and, from
its state at each switch of the uncertainty, computes the exact minimum of the following peak of
``|e_y|`` over the segment, knowing that f persists until the next switch (it does): the peak
form of :func:`lstmac.bounds._trajopt.optimal_inputs` (an epigraph linear program per
iteration, through the loop's own step, with the actuator's limits and the commands already
sent).  No controller that reaches the switch in that state can do better on that segment; a
controller whose peak equals its certificate is optimal there.  ``benchmarks/references.py``
runs the bounds and their certificates on the benchmark's schedules.

With ``late = L`` the certificate is that of a controller told of the switch ``L`` samples late (the
limit a measuring controller can reach, ``mpc-measured``): its first ``L`` commands after the switch
are the run's own, computed before the switch could be seen, and only the later ones are free.

:func:`authority_bound` names the switches after which the canceller (``oracle``) runs into the rate or
the position limit: there the actuator's authority, not the information, decides the peak, and the
per-switch tables list them apart.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from lstmac._errors import ConfigError
from lstmac._jax import jnp
from lstmac.bounds._prediction import PerfectModel
from lstmac.bounds._trajopt import optimal_inputs, schedule_of
from lstmac.core.component import LoopModel
from lstmac.core.simulator import Simulator
from lstmac.core.uncertainty import Uncertainty
from lstmac.core.units import display_unit

__all__ = ["PeakCertificate", "peak_certificates", "authority_bound", "segment_steps"]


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
    #: the commands after the switch taken as the run's own (a controller told of it late), 0 for none
    late: int = 0

    @property
    def ratio(self) -> float:
        return self.peak / self.minimum if self.minimum > 0 else float("inf")


def peak_certificates(
    simulator: Simulator,
    uncertainty: Uncertainty,
    records: Mapping[str, np.ndarray],
    *,
    duration: float,
    iterations: int = 30,
    skip_below: float = 0.02,
    output_unit: str | None = None,
    laws: tuple[str, ...] = ("held", "canceller"),
    late: int = 0,
) -> list[PeakCertificate]:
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
            ``held`` is searched, and so it is where the loop samples its controllers once per step
            (``sampling = "step"``: a law evaluated at every stage is not realisable there).
        late: the first ``late`` commands after each switch are the run's own (``u_cmd``): the least
            peak of a controller told of the switch ``late`` samples late (``mpc-measured``'s limit);
            only ``held`` is searched then.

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
    conv = display_unit(unit)[0]
    model = LoopModel(
        design, simulator.actuator, simulator.reference, simulator.solver, simulator.sensors, dt, simulator.sampling
    )
    perfect = PerfectModel.of(model)
    act = simulator.actuator
    lag = bool(act.lag)
    delay = 0 if simulator.sensors is None else simulator.sensors.command_delay(dt)
    if lag:
        raise ConfigError(
            "peak certificates need the limiter's output at the switch, which a lagged actuator does "
            "not record: certify in the ideal or limits setting"
        )
    if (delay or late) and "u_cmd" not in records:
        raise ConfigError("under a command delay, or told late, the certificate needs the recorded commands 'u_cmd'")
    if isinstance(late, bool) or not isinstance(late, (int, np.integer)) or late < 0:
        raise ConfigError(f"peak_certificates late must be a whole number of samples >= 0, got {late!r}")
    held_only = bool(delay or late or getattr(simulator, "sampling", "stage") == "step")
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
        peak = float(np.max(np.abs(e[k0 : k1 + 1])))
        if peak < floor or k1 <= k0:
            continue
        t0 = time.perf_counter()
        n = k1 - k0
        a_prev = u[k0 - 1] if k0 > 0 else np.zeros(pl.m)
        # a start the limits allow: the run's own inputs (commands already sent stay as they were)
        a_init = u[k0:k1].copy()
        # the commands sent before the switch reach the actuator first (a delay); told late, the run's
        # own next `late` commands are fixed too
        sent = (
            np.asarray(records["u_cmd"])[max(0, k0 - delay) : k0 + late][:n] if delay or late else np.zeros((0, pl.m))
        )
        sched = schedule_of(uncertainty, n, dt, k0=k0)
        least = np.inf
        for law in laws:
            if law != "held" and held_only:
                continue
            stage = law != "held"
            _, info = optimal_inputs(
                perfect,
                sched,
                (x[k0], x_m[k0], u[k0]),
                jnp.asarray(a_prev),
                k0=k0,
                n_steps=n,
                a_init=a_init,
                fixed=() if stage else sent,
                objective="peak",
                iterations=iterations,
                feedback=np.asarray(design.K) if stage else None,
                cancel=law == "canceller",
                v_init=np.zeros((n, pl.m)) if stage else None,
            )
            least = min(least, float(info["value"]))
        out.append(
            PeakCertificate(i, starts[i], k1 * dt, seg.label, peak, least * conv, time.perf_counter() - t0, int(late))
        )
    return out


def segment_steps(uncertainty: Uncertainty, duration: float, dt: float) -> list[tuple[int, int, int]]:
    """``(segment, first step, last step)`` of every segment that starts inside a run of ``duration``."""
    n_total = int(round(duration / dt))
    starts = [float(s.start) for s in uncertainty.segments]
    out = []
    for i in range(len(starts)):
        k0 = int(round(starts[i] / dt))
        if k0 >= n_total:
            break
        k1 = min(n_total, int(round(starts[i + 1] / dt)) if i + 1 < len(starts) else n_total)
        out.append((i, k0, k1))
    return out


def authority_bound(
    records: Mapping[str, np.ndarray], uncertainty: Uncertainty, *, duration: float, dt: float
) -> dict[int, bool]:
    """Per segment of a run of the canceller (``oracle``): whether the rate or the position limit binds in
    it (``rate_sat`` or ``mag_sat`` nonzero at some step).  There the actuator's authority decides the peak
    after the switch: no controller, told at once or late, can do better than the limits allow.

    Arguments:
        records: the canceller's records (``rate_sat``, ``mag_sat``).
        uncertainty: the run's schedule.
        duration, dt: the run's length and step (s).

    Returns:
        ``{segment: bound}`` for every segment that starts inside the run.
    """
    for name in ("rate_sat", "mag_sat"):
        if name not in records:
            raise ConfigError(f"authority_bound needs the canceller's recorded signal {name!r}")
    sat = np.abs(np.asarray(records["rate_sat"])) + np.abs(np.asarray(records["mag_sat"]))
    sat = sat.reshape(sat.shape[0], -1).sum(axis=1)
    return {i: bool(np.any(sat[k0:k1] > 0)) for i, k0, k1 in segment_steps(uncertainty, duration, dt)}
