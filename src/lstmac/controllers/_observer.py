"""What the sampled-data peers (``indi``, ``eso``, ``kf-dob``) share: the nominal plant over one
step, the actuator position over the last step, and the one-step residual.

**The nominal plant over a step.**  With the input ``a`` and the command ``r`` held over
``[t_(k-1), t_k]`` the augmented plant of docs/method.md section 1, ``x' = A x + B (a + f) + B_m r``, gives
exactly (a zero-order hold; :func:`zoh`, the exponential of the block matrix ``[[A, B], [0, 0]] dt``)

    x_k = Phi x_(k-1) + Gamma (a_(k-1) + f) + Gamma_m r_(k-1),
    Phi = e^(A dt),   Gamma = int_0^dt e^(A s) ds B,   Gamma_m = int_0^dt e^(A s) ds B_m

for a constant f.  The loop's piecewise-constant commands are held over each step (they decide
their level at the step's midpoint), so ``r_(k-1)``, the command a component saw at the last step
start, is the one over the whole step.

**The one-step residual** (time-delay estimation, Youcef-Toumi and Ito, "A time delay controller
for systems with unknown dynamics", ASME J. Dyn. Sys. Meas. Control 112(1), 1990): solving the step
for f,

    rho_k = pinv(Gamma) (x_k - Phi x_(k-1) - Gamma_m r_(k-1)) - a_(k-1)

(:func:`residual`), which is f itself for a constant f under the held input.  The loop's input is
not held everywhere: with the default ``sampling = "stage"`` the baseline ``-K x`` is evaluated at
every solver stage, so under an actuator without a lag the input moves by ``-K (x(t) - x_(k-1))``
inside the step and the residual carries an error of about ``K (x_k - x_(k-1)) / 2`` (order dt;
it vanishes as the state settles); with ``sampling = "step"`` (a digital flight computer) or
under a command delay (the actuator then receives a command held over the step) the input is held
and the model exact up to the solver.

**The actuator position over the last step** (``position``):

* ``"measured"``: what a position sensor on the actuator reads, ``Context.surface``.  Without a
  lag that is the limiter's output ``a_(k-1) = u_prev``, held over the step.  Under a first-order
  lag the surface moves inside the step; the position over it is then taken as the mean of the
  surface at its two ends, ``(surface_(k-1) + surface_k) / 2`` (the trapezoidal rule for the
  input's average; exact for a surface moving linearly, within O(dt^2) of the mean of an
  exponential approach);
* ``"modelled"``: the controller's own model of the actuator (:class:`ActuatorModel`), driven by
  the commands it sent itself, ``u_cmd_k = u_bl_k + u_own_k`` (a component knows only its own
  share: exact when it is the loop's only component), through the known command delay of ``d``
  steps (a ring buffer of the last ``d`` commands), the limiter as the actuator applies it at a step
  start, ``a_k = sat(clip(u, a_(k-1) - R dt, a_(k-1) + R dt))`` (the same as
  ``clip(a_(k-1) + clip(u - a_(k-1), +-R dt), u_min, u_max)``), and the lag discretised exactly for
  a held limiter output, ``surface_k = e^(-dt/tau) surface_(k-1) + (1 - e^(-dt/tau)) a_(k-1)``;
  under a lag the position over the step is again the mean of the two ends.  Without a sensor it
  is what an aircraft without actuator position feedback can do.

Both start at the loop's initial actuator position (``u_prev`` and ``surface`` at step 0).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, NamedTuple

import equinox as eqx
import numpy as np
import scipy.linalg as sla

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import Component, Context, LoopModel
from lstmac.core.signals import Role

__all__ = [
    "CurrentEstimator",
    "EstimatorState",
    "zoh",
    "Nominal",
    "ActuatorModel",
    "PositionState",
    "init_position",
    "last_position",
    "residual",
    "POSITIONS",
]

#: the ways to know the actuator position over the last step
POSITIONS = ("measured", "modelled")


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^(A dt), int_0^dt e^(A s) ds B)``: the exponential of ``[[A, B], [0, 0]] dt``."""
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = sla.expm(M * dt)
    return E[:n, :n], E[:n, n:]


class Nominal(NamedTuple):
    """The nominal plant over one step (numpy; see the module docstring)."""

    Phi: np.ndarray  # e^(A dt) (n, n)
    Gamma: np.ndarray  # int e^(A s) ds B (n, m)
    Gamma_m: np.ndarray  # int e^(A s) ds B_m (n, s)
    Gamma_pinv: np.ndarray  # pinv(Gamma) (m, n)

    @classmethod
    def of(cls, design: ClosedLoopDesign, dt: float) -> Nominal:
        A, B, B_m = np.asarray(design.A), np.asarray(design.B), np.asarray(design.B_m)
        m = B.shape[1]
        with np.errstate(all="ignore"):
            Phi, GB = zoh(A, np.concatenate([B, B_m], axis=1), dt)
        if not (np.all(np.isfinite(Phi)) and np.all(np.isfinite(GB))):
            raise ConfigError(f"the plant over one step of dt = {dt:g} s overflows: the step is far too long")
        Gamma, Gamma_m = GB[:, :m], GB[:, m:]
        try:
            rank, pinv = np.linalg.matrix_rank(Gamma), np.linalg.pinv(Gamma)
        except np.linalg.LinAlgError as exc:
            raise ConfigError(f"the plant's input matrix over one step of dt = {dt:g} s: {exc}") from None
        if rank < m or not np.all(np.isfinite(pinv)):
            raise ConfigError(
                "the plant's input matrix over one step has rank below the input count: the "
                "matched uncertainty cannot be solved for"
            )
        return cls(Phi, Gamma, Gamma_m, pinv)


class ActuatorModel(eqx.Module):
    """A controller's model of the loop's actuator and command delay (:meth:`of`); the default is
    the ideal actuator without a delay (a component not attached to a loop)."""

    rate: Array  # rate limit R (m,), inf for none
    u_min: Array  # magnitude limits (m,), -+inf for none
    u_max: Array
    dt: float = eqx.field(static=True)
    lag: float = eqx.field(static=True, default=0.0)  # the first-order lag tau (s), 0 for none
    delay: int = eqx.field(static=True, default=0)  # command delay d (steps)
    noise_std: tuple[float, ...] | None = eqx.field(static=True, default=None)  # the sensors' (n_p,), if any

    @classmethod
    def ideal(cls, m: int, dt: float) -> ActuatorModel:
        inf = jnp.full(m, jnp.inf)
        return cls(inf, -inf, inf, float(dt))

    @classmethod
    def of(cls, model: LoopModel, m: int) -> ActuatorModel:
        """The loop's actuator limits and lag, and its sensors' command delay and noise."""
        act, sens, dt = model.actuator, model.sensors, float(model.dt)

        def vec(name: str, default: float) -> Array:
            value = getattr(act, name, None)
            return jnp.full(m, default) if value is None else jnp.broadcast_to(jnp.asarray(value, dtype=float), (m,))

        noise = None
        if sens is not None and getattr(sens, "noisy", False):
            noise = tuple(float(v) for v in np.ravel(np.asarray(sens.noise_std)))
        return cls(
            vec("rate_max", math.inf),
            vec("u_min", -math.inf),
            vec("u_max", math.inf),
            dt,
            float(getattr(act, "lag", 0.0) or 0.0),
            0 if sens is None else int(sens.command_delay(dt)),
            noise,
        )

    @property
    def decay(self) -> float:
        """``e^(-dt / tau)`` of the lag over one step (0 without a lag: unused)."""
        return math.exp(-self.dt / self.lag) if self.lag else 0.0

    def limiter(self, u: Array, a_prev: Array) -> Array:
        """The limiter's output at a step start (as :meth:`lstmac.SaturatingActuator.sample`)."""
        step = self.rate * self.dt
        return jnp.clip(jnp.clip(u, a_prev - step, a_prev + step), self.u_min, self.u_max)


class PositionState(NamedTuple):
    """The actuator model's state in a component's discrete state, after the sample at step k."""

    a: Array  # the modelled limiter output that started the last step, a_(k-1) (m,)
    surface: Array  # the modelled surface at t_k (m,) (= a without a lag)
    buffer: Array  # the commands sent and not yet delivered (d, m); (0, m) without a delay
    measured: Array  # the measured surface at t_k (Context.surface) (m,)


def init_position(act: ActuatorModel, m: int) -> PositionState:
    """Zeros (the first sample sets them to the loop's initial actuator position)."""
    z = jnp.zeros(m)
    return PositionState(z, z, jnp.zeros((act.delay, m)), z)


def last_position(
    act: ActuatorModel, position: str, state: PositionState, last_cmd: Array, ctx: Context
) -> tuple[Array, Array, Array, PositionState]:
    """The actuator over the step that just ended, at the sample of step k.

    Arguments:
        act: the actuator model.
        position: ``"measured"`` or ``"modelled"``.
        state: the state after the sample of step k - 1.
        last_cmd: the command this component sent at step k - 1, ``u_bl_(k-1) + u_own_(k-1)``.
        ctx: the context of step k's sample.

    Returns:
        ``(p, a, v, state)``: the position over the last step (what the residual subtracts), the
        limiter's output a_(k-1) that started it, the command ``v = u_cmd_(k-1-d)`` the actuator
        received for it (modelled: the controller's own), and the new state.  At step 0 (no
        step before) ``p = a = v = u_prev`` and the state starts from the loop's actuator position.
    """
    first = ctx.step == 0
    surf_now = ctx.u_prev if ctx.surface is None else ctx.surface
    if act.delay:
        slot = (ctx.step - 1) % act.delay
        delivered = state.buffer[slot]
        buffer = state.buffer.at[slot].set(last_cmd)
    else:
        delivered, buffer = last_cmd, state.buffer
    a_model = act.limiter(delivered, state.a)
    if act.lag:
        surf_model = act.decay * state.surface + (1.0 - act.decay) * a_model
        p_model = 0.5 * (state.surface + surf_model)
        p_meas = 0.5 * (state.measured + surf_now)
    else:
        surf_model, p_model, p_meas = a_model, a_model, ctx.u_prev
    if position == "measured":
        p, a = p_meas, ctx.u_prev
    else:
        p, a = p_model, a_model
    new = PositionState(a_model, surf_model, buffer, surf_now)
    # step 0: everything starts at the loop's initial actuator position
    start = PositionState(ctx.u_prev, surf_now, jnp.broadcast_to(ctx.u_prev, buffer.shape), surf_now)
    new = PositionState(*(jnp.where(first, s, v) for s, v in zip(start, new)))
    pick = lambda v: jnp.where(first, ctx.u_prev, v)  # noqa: E731
    return pick(p), pick(a), pick(delivered), new


def residual(Gamma_pinv: Array, Phi: Array, Gamma_m: Array, x: Array, x_prev: Array, r_prev: Array, p: Array) -> Array:
    """``rho_k = pinv(Gamma) (x_k - Phi x_(k-1) - Gamma_m r_(k-1)) - p_(k-1)`` (see the module docstring)."""
    return Gamma_pinv @ (x - Phi @ x_prev - Gamma_m @ r_prev) - p


class EstimatorState(NamedTuple):
    """The discrete state of a current estimator of ``[x; f]`` (after the sample at step k)."""

    z: Array  # [x_hat; f_hat] (n + m,)
    r_prev: Array  # r_k (s,)
    last_cmd: Array  # u_bl,k + u_k: the command sent (m,)
    position: PositionState


class CurrentEstimator(Component):
    """A current estimator of ``[x; f]`` over the nominal step, whose estimate of f is cancelled: the
    common part of ``eso`` and ``kf-dob``, which differ only in the gain ``L`` (n + m, n).

    Each step: predict over the last step, correct with the measured state,

        x_pred = Phi x_hat + Gamma (a_(k-1) + f_hat) + Gamma_m r_(k-1)
        [x_hat; f_hat] = [x_pred; f_hat] + L (x_k - x_pred),     u_<tag> = -f_hat (held over the step)

    the first sample starting from the measured state and ``f_hat = 0``.  A subclass sets ``tag`` (the
    signals ``u_<tag>`` and ``f_hat_<tag>``), builds its gain and calls :meth:`_set_nominal`.
    """

    tag: ClassVar[str] = ""

    Phi: Array
    Gamma: Array
    Gamma_m: Array
    L: Array
    A: Array
    act: ActuatorModel
    dt: float = eqx.field(static=True)
    position: str = eqx.field(static=True)

    def _set_nominal(self, design: Any, dt: float, position: str) -> Nominal:
        """Set the nominal step's matrices, the design's A (for :meth:`check`), the ideal actuator model
        (the loop's comes with :meth:`attach`), ``dt`` and ``position``; returns the nominal step."""
        nom = Nominal.of(design, dt)
        self.Phi, self.Gamma, self.Gamma_m = jnp.asarray(nom.Phi), jnp.asarray(nom.Gamma), jnp.asarray(nom.Gamma_m)
        self.A = jnp.asarray(design.A)
        self.act = ActuatorModel.ideal(design.plant.m, dt)
        self.dt = dt
        self.position = str(position)
        return nom

    def attach(self, model: LoopModel) -> CurrentEstimator:
        return eqx.tree_at(lambda c: c.act, self, ActuatorModel.of(model, self.Gamma.shape[1]))

    def check(self, design: ClosedLoopDesign) -> None:
        if self.A.shape != design.A.shape or not np.allclose(np.asarray(self.A), design.A, rtol=1e-12):
            raise ConfigError(
                f"this {self.kind} controller was built for another design: build it with {type(self).__name__}(design)"
            )

    def sample_time(self) -> float:
        """The step of the nominal model and of the gain."""
        return self.dt

    def signal_roles(self) -> dict[str, Role]:
        return {f"u_{self.tag}": Role.CONTROL, f"f_hat_{self.tag}": Role.ESTIMATE}

    def init(self, key: Array) -> tuple[None, EstimatorState]:
        n, m = self.Gamma.shape
        return None, EstimatorState(
            jnp.zeros(n + m), jnp.zeros(self.Gamma_m.shape[1]), jnp.zeros(m), init_position(self.act, m)
        )

    def sample(self, cont: None, disc: EstimatorState, ctx: Context) -> EstimatorState:
        n = self.Phi.shape[0]
        p, _, _, pos = last_position(self.act, self.position, disc.position, disc.last_cmd, ctx)
        x_hat, f_hat = disc.z[:n], disc.z[n:]
        x_pred = self.Phi @ x_hat + self.Gamma @ (p + f_hat) + self.Gamma_m @ disc.r_prev
        z = jnp.concatenate([x_pred, f_hat]) + self.L @ (ctx.x - x_pred)
        z = jnp.where(ctx.step == 0, jnp.concatenate([ctx.x, jnp.zeros_like(f_hat)]), z)
        return EstimatorState(z, ctx.r, ctx.u_bl - z[n:], pos)

    def evaluate(self, cont: None, disc: EstimatorState, ctx: Context) -> tuple[dict[str, Array], None]:
        f_hat = disc.z[self.Phi.shape[0] :]
        return {f"u_{self.tag}": -f_hat, f"f_hat_{self.tag}": f_hat}, None
