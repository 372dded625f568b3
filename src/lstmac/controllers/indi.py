"""Incremental nonlinear dynamic inversion (kind ``indi``), as a sampled-data law on the baseline.

Sieberling, Chu and Mulder, "Robust flight control using incremental nonlinear dynamic inversion
and angular acceleration prediction", J. Guidance, Control, and Dynamics 33(6), 2010; Smeur, Chu
and de Croon, "Adaptive incremental nonlinear dynamic inversion for attitude control of micro air
vehicles", JGCD 39(3), 2016; the estimate is the time-delay estimate of Youcef-Toumi and Ito, ASME
J. Dyn. Sys. Meas. Control 112(1), 1990.  INDI does not model f: it measures what the nominal model
cannot explain over the last step and cancels it at the next one.  Over one step of ``dt`` with the
actuator position ``a`` held (:mod:`lstmac.controllers._observer`),

    x_k = Phi x_(k-1) + Gamma (a_(k-1) + f) + Gamma_m r_(k-1),   Phi = e^(A dt), Gamma = int_0^dt e^(A s) ds B

so the increment of the state the input did not cause is the residual

    rho_k = pinv(Gamma) (x_k - Phi x_(k-1) - Gamma_m r_(k-1)) - a_(k-1)
    f_hat_k = F(z) rho_k,        u_indi = -f_hat_k   (held over the step),   f_hat_indi = f_hat_k

``u_cmd = u_bl - f_hat`` is the incremental law of the papers: ``u_k = a_(k-1) + u_bl,k -
pinv(Gamma) (x_k - Phi x_(k-1) - Gamma_m r_(k-1))``, the last actuator position plus the increment
that makes the next step follow the nominal model under the baseline.  ``a_(k-1)`` is the actuator
position over the last step (``position``: the sensor's or the controller's own actuator model;
under a lag the mean of the surface at the two ends of the step); the first step (no sample before
it) has ``rho_0 = 0``.

**The filter.**  ``F(z)`` is a second-order Butterworth low-pass of cut-off ``cutoff`` (rad/s),
the analog prototype mapped to the step by the bilinear (Tustin) transform with the cut-off
prewarped (``scipy.signal.butter(2, cutoff / 2 pi, fs = 1 / dt)``), run per input channel
(``y_k = b0 rho_k + b1 rho_(k-1) + b2 rho_(k-2) - a1 y_(k-1) - a2 y_(k-2)``).  The papers filter the
measured state derivative, the actuator position and the command by the *same* filter so that the
increments are synchronised (Sieberling et al. sec. IV; Smeur et al. sec. III.B); the residual is a
fixed linear combination of those channels (``x_k``, ``x_(k-1)``, ``r_(k-1)``, ``a_(k-1)``), and a
linear time-invariant filter commutes with it, so filtering every channel and then taking the
residual is identical to filtering the residual, which is what is done.  Without the filter
(``filter = false``) ``f_hat = rho``: exact for a constant f under a held input, and as noisy as the
state's difference over one step.  The cut-off must lie below the Nyquist frequency ``pi / dt``.

**Pseudo-control hedging** (Johnson and Calise, "Limited authority adaptive flight control for
reusable launch vehicles", JGCD 26(6), 2003), ``hedging = true``: the controller keeps the plant's
response ``h`` to the input the actuator did not deliver,

    h_k = Phi h_(k-1) + Gamma (a_(k-1) - v_(k-1)),   v_(k-1) = u_cmd_(k-1-d)  (the command that produced a_(k-1)),
    u_indi = -f_hat_k + K h_k

so that the baseline acts on the hedged state ``xi = x - h``: ``u_cmd = -K (x - h) - f_hat``.  Then,
with ``a_(k-1) = v_(k-1) + (a_(k-1) - v_(k-1))``,

    xi_k = x_k - h_k = Phi x_(k-1) + Gamma (a_(k-1) + f) + Gamma_m r_(k-1) - Phi h_(k-1) - Gamma (a_(k-1) - v_(k-1))
         = Phi xi_(k-1) + Gamma (v_(k-1) + f) + Gamma_m r_(k-1),   v = -K xi - f_hat (d steps before)

which is the nominal loop driven by the commands as sent, as if the actuator delivered them: with
``f_hat = f`` the hedged state follows the reference model ``x_m`` unsaturated, and the baseline (its
integrator above all) does not wind up on the part of its command the actuator cannot deliver.  The
hedge runs on the nominal *plant* ``(Phi, Gamma)``: only then does the difference close on the
reference model (with the reference model's ``e^(A_m dt)`` in place of ``Phi`` the difference would
carry an extra ``Gamma K h``).  So ``h`` decays after a saturation as the open-loop plant does: for
an open-loop unstable plant it grows, and hedging should then stay off.  ``a_(k-1)`` is the position
of the residual (under a lag the hedge also takes up the lag's delay); ``v`` is always the
controller's own command through its model of the delay.  Without hedging ``h`` is absent.

Both the held input and the model are exact with ``sampling = "step"`` (or under a command delay)
for the controller alone in the loop; with the default ``sampling = "stage"`` the baseline moves
inside the step and the residual carries an error of order ``K (x_k - x_(k-1)) / 2`` (see
:mod:`lstmac.controllers._observer`).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal, NamedTuple

import equinox as eqx
import numpy as np
import scipy.signal
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac._strict import StrictModel
from lstmac.controllers._observer import ActuatorModel, Nominal, PositionState, init_position, last_position, residual
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import BuildContext, Component, Context, LoopModel, check_step, require_design, validated
from lstmac.core.signals import Role

__all__ = ["INDI", "INDIConfig", "butterworth"]


class INDIConfig(StrictModel):
    """Settings of INDI (``[controller.indi]``)."""

    cutoff: float = Field(
        60.0,
        gt=0,
        description="cut-off of the second-order Butterworth low-pass on the residual "
        "in rad/s (default 60); below the Nyquist frequency pi / dt",
    )
    filter: bool = Field(
        True, description="filter the residual (default true); without it f_hat is the one-step residual itself"
    )
    position: Literal["measured", "modelled"] = Field(
        "measured",
        description="the actuator position over the last step: the position sensor's (measured, "
        "default) or the controller's model of the actuator driven by its own commands "
        "(modelled)",
    )
    hedging: bool = Field(
        False,
        description="pseudo-control hedging: the baseline acts on the state less the "
        "plant's response to the input the actuator did not deliver",
    )


def butterworth(cutoff: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(b, a)`` of the second-order digital Butterworth low-pass (Tustin, prewarped), ``a[0] = 1``."""
    b, a = scipy.signal.butter(2, cutoff / (2.0 * math.pi), btype="low", fs=1.0 / dt)
    return np.asarray(b, dtype=float) / a[0], np.asarray(a, dtype=float) / a[0]


class INDIState(NamedTuple):
    """INDI's discrete state (after the sample at step k)."""

    x_prev: Array  # x_k (n,)
    r_prev: Array  # r_k (s,)
    last_cmd: Array  # u_bl,k + u_indi,k: the command sent (m,)
    position: PositionState
    filt: Array  # (4, m): rho_k, rho_(k-1), y_k, y_(k-1)
    hedge: Array  # h_k (n,), or (0,) without hedging
    f_hat: Array  # (m,)
    u: Array  # (m,)


class INDI(Component):
    """Incremental nonlinear dynamic inversion (see the module docstring).

    Arguments:
        design: the closed-loop design (A, B, B_m, K).
        dt: the step the law runs at (the simulation step).
        cutoff, filter, position, hedging: as in :class:`INDIConfig`.
    """

    kind: ClassVar[str] = "indi"
    Config: ClassVar[type[BaseModel]] = INDIConfig

    Phi: Array
    Gamma: Array
    Gamma_m: Array
    Gamma_pinv: Array
    A: Array
    K: Array
    b: Array
    a: Array
    act: ActuatorModel
    dt: float = eqx.field(static=True)
    cutoff: Array  # an array, not static: a tuning search compiles the loop once
    filtered: bool = eqx.field(static=True)
    position: str = eqx.field(static=True)
    hedging: bool = eqx.field(static=True)

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        dt: float = 0.01,
        cutoff: float = 60.0,
        filter: bool = True,
        position: str = "measured",
        hedging: bool = False,
    ) -> None:
        design = require_design(design, "INDI")
        cfg = validated(
            INDIConfig, "INDI (indi)", {"cutoff": cutoff, "filter": filter, "position": position, "hedging": hedging}
        )
        dt = check_step(dt, "INDI")
        nyquist = math.pi / dt
        if cfg.filter and not cfg.cutoff < nyquist:
            raise ConfigError(
                f"invalid INDI (indi) arguments: cutoff: {cfg.cutoff:g} rad/s must be below the "
                f"Nyquist frequency pi / dt = {nyquist:.4g} rad/s of the step dt = {dt:g} s"
            )
        nom = Nominal.of(design, dt)
        self.Phi, self.Gamma, self.Gamma_m = jnp.asarray(nom.Phi), jnp.asarray(nom.Gamma), jnp.asarray(nom.Gamma_m)
        self.Gamma_pinv = jnp.asarray(nom.Gamma_pinv)
        self.A = jnp.asarray(design.A)
        self.K = jnp.asarray(design.K)
        if cfg.filter:
            b, a = butterworth(cfg.cutoff, dt)
        else:
            b, a = np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0])
        self.b, self.a = jnp.asarray(b), jnp.asarray(a)
        self.act = ActuatorModel.ideal(design.plant.m, dt)
        self.dt = dt
        self.cutoff = jnp.asarray(float(cfg.cutoff))
        self.filtered = bool(cfg.filter)
        self.position = str(cfg.position)
        self.hedging = bool(cfg.hedging)

    @classmethod
    def from_config(cls, config: INDIConfig, build: BuildContext) -> INDI:
        return cls(
            build.design,
            dt=build.dt,
            cutoff=config.cutoff,
            filter=config.filter,
            position=config.position,
            hedging=config.hedging,
        )

    def attach(self, model: LoopModel) -> INDI:
        return eqx.tree_at(lambda c: c.act, self, ActuatorModel.of(model, self.K.shape[0]))

    def check(self, design: ClosedLoopDesign) -> None:
        if (
            self.A.shape != design.A.shape
            or not np.allclose(np.asarray(self.A), design.A, rtol=1e-12)
            or not np.allclose(np.asarray(self.K), design.K, rtol=1e-12)
        ):
            raise ConfigError("this INDI controller was built for another design: build it with INDI(design)")

    def sample_time(self) -> float:
        """The step of the nominal model and of the filter."""
        return self.dt

    def signal_roles(self) -> dict[str, Role]:
        return {"u_indi": Role.CONTROL, "f_hat_indi": Role.ESTIMATE}

    def summary(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "cutoff": float(self.cutoff),
            "filter": self.filtered,
            "position": self.position,
            "hedging": self.hedging,
            "dt": self.dt,
        }

    def init(self, key: Array) -> tuple[None, INDIState]:
        n, m = self.Gamma.shape
        s = self.Gamma_m.shape[1]
        z = jnp.zeros(m)
        return None, INDIState(
            jnp.zeros(n),
            jnp.zeros(s),
            z,
            init_position(self.act, m),
            jnp.zeros((4, m)),
            jnp.zeros(n if self.hedging else 0),
            z,
            z,
        )

    def sample(self, cont: None, disc: INDIState, ctx: Context) -> INDIState:
        first = ctx.step == 0
        p, _, v, pos = last_position(self.act, self.position, disc.position, disc.last_cmd, ctx)
        rho = jnp.where(
            first, 0.0, residual(self.Gamma_pinv, self.Phi, self.Gamma_m, ctx.x, disc.x_prev, disc.r_prev, p)
        )
        if self.filtered:
            b, a = self.b, self.a
            r1, r2, y1, y2 = disc.filt
            y = b[0] * rho + b[1] * r1 + b[2] * r2 - a[1] * y1 - a[2] * y2
            filt = jnp.stack([rho, r1, y, y1])
        else:
            y, filt = rho, disc.filt
        u = -y
        hedge = disc.hedge
        if self.hedging:
            hedge = jnp.where(first, 0.0, self.Phi @ disc.hedge + self.Gamma @ (p - v))
            u = u + self.K @ hedge
        return INDIState(ctx.x, ctx.r, ctx.u_bl + u, pos, filt, hedge, y, u)

    def evaluate(self, cont: None, disc: INDIState, ctx: Context) -> tuple[dict[str, Array], None]:
        return {"u_indi": disc.u, "f_hat_indi": disc.f_hat}, None
