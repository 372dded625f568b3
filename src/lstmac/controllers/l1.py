"""L1 adaptive control with the piecewise-constant adaptation law (kind ``l1``).

Hovakimyan and Cao, *L1 Adaptive Control Theory*, SIAM 2010, sec. 3.3 (the
piecewise-constant law), on top of the baseline LQR and the reference model of docs/method.md
section 1.  With ``u = u_bl + u_l1`` the plant is ``x' = A_m x + B (u_l1 + f) + B_m r``, and

    state predictor   x_hat' = A_m x_hat + B u_l1 + sigma_hat + B_m r
    adaptation        sigma_hat(i T_s) = -Phi(T_s)^-1 e^(A_m T_s) (x_hat - x)(i T_s),
                      Phi(T_s) = A_m^-1 (e^(A_m T_s) - I),  held over [i T_s, (i+1) T_s)
    control law       u_l1 = -C(s) sigma_m,   sigma_m = (B^T B)^-1 B^T sigma_hat (the matched part),
                      C(s) = omega / (s + omega), a first-order low-pass filter

With ``predictor_input = "applied"`` the predictor is fed the input the plant received (the
actuator's output of the previous step, ``u_prev``) minus the baseline, ``B (u_prev - u_bl)``,
instead of ``B u_l1``: under saturation the predictor then sees the input that was really
applied, so that sigma_hat does not absorb the clipped part of u_l1 as uncertainty (the idea of
Johnson and Calise's pseudo-control hedging: the adaptation must not "see" the actuator's limits;
the one-step delay of ``u_prev`` is the loop's, and without limits the two variants agree to O(dt)).

``T_s`` is the simulation step (the law runs once per step); the filter bandwidth
``omega`` is the tuning knob: it trades the speed of the cancellation against the
robustness margin and the high-frequency content of the command.  ``f_hat_l1 = sigma_m``
is its estimate of f.  The predictor starts at the plant's initial state assumed zero.
"""

from __future__ import annotations

from typing import ClassVar, Literal

import equinox as eqx
import numpy as np
import scipy.linalg as sla
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac._strict import StrictModel
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import (
    BuildContext,
    Component,
    Context,
    check_step,
    require_design,
    validated,
)
from lstmac.core.signals import Role

__all__ = ["L1Adaptive", "L1Config", "adaptation_gain"]


class L1Config(StrictModel):
    """Settings of the L1 controller (``[controller.l1]``)."""

    omega: float = Field(20.0, gt=0, description="bandwidth of the low-pass filter C(s) in rad/s (default 20)")
    predictor_input: Literal["commanded", "applied"] = Field(
        "commanded",
        description="what the state predictor is fed: the commanded L1 input (default) or the input "
        "the plant received minus the baseline (applied)",
    )


def adaptation_gain(A_m: np.ndarray, T_s: float) -> np.ndarray:
    """``-Phi(T_s)^-1 e^(A_m T_s)`` of the piecewise-constant law (n x n)."""
    E = sla.expm(A_m * T_s)
    Phi = np.linalg.solve(A_m, E - np.eye(A_m.shape[0]))
    return -np.linalg.solve(Phi, E)


class L1Adaptive(Component):
    """L1 adaptive control (see the module docstring).

    Arguments:
        design: the closed-loop design (A_m, B, B_m).
        dt: the adaptation sampling time T_s (the simulation step).
        omega: the filter bandwidth (rad/s).
        predictor_input: ``"commanded"`` (``B u_l1``) or ``"applied"`` (``B (u_prev - u_bl)``).
    """

    kind: ClassVar[str] = "l1"
    Config: ClassVar[type[BaseModel]] = L1Config

    A_m: Array
    B: Array
    B_m: Array
    B_pinv: Array
    gain: Array
    omega: Array
    dt: float = eqx.field(static=True)
    predictor_input: str = eqx.field(static=True)

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        dt: float = 0.01,
        omega: float = 20.0,
        predictor_input: str = "commanded",
    ) -> None:
        design = require_design(design, "L1Adaptive")
        cfg = validated(L1Config, "L1Adaptive (l1)", {"omega": omega, "predictor_input": predictor_input})
        omega = cfg.omega
        self.predictor_input = cfg.predictor_input
        dt = check_step(dt, "L1Adaptive")
        self.A_m = jnp.asarray(design.A_m)
        self.B = jnp.asarray(design.B)
        self.B_m = jnp.asarray(design.B_m)
        self.B_pinv = jnp.asarray(np.linalg.pinv(design.B))
        self.gain = jnp.asarray(adaptation_gain(np.asarray(design.A_m), float(dt)))
        self.omega = jnp.asarray(float(omega))
        self.dt = float(dt)

    @classmethod
    def from_config(cls, config: L1Config, build: BuildContext) -> L1Adaptive:
        return cls(build.design, dt=build.dt, omega=config.omega, predictor_input=config.predictor_input)

    def check(self, design: ClosedLoopDesign) -> None:
        if self.A_m.shape != design.A_m.shape or not np.allclose(np.asarray(self.A_m), design.A_m, rtol=1e-12):
            raise ConfigError("this L1 controller was built for another design: build it with L1Adaptive(design)")

    def sample_time(self) -> float:
        """T_s: the adaptation law's gain is computed for this step."""
        return self.dt

    def signal_roles(self) -> dict[str, Role]:
        return {"u_l1": Role.CONTROL, "f_hat_l1": Role.ESTIMATE}

    def init(self, key: Array) -> tuple[tuple[Array, Array], Array]:
        n, m = self.B.shape
        return (jnp.zeros(n), jnp.zeros(m)), jnp.zeros(n)  # (x_hat, filter state), sigma_hat

    def sample(self, cont: tuple[Array, Array], disc: Array, ctx: Context) -> Array:
        x_hat, _ = cont
        return self.gain @ (x_hat - ctx.x)  # the piecewise-constant law

    def evaluate(self, cont: tuple[Array, Array], disc: Array, ctx: Context) -> tuple[dict[str, Array], tuple]:
        x_hat, u_l1 = cont
        sigma = disc
        sigma_m = self.B_pinv @ sigma
        fed = u_l1 if self.predictor_input == "commanded" else ctx.u_prev - ctx.u_bl
        dx_hat = self.A_m @ x_hat + self.B @ fed + sigma + self.B_m @ ctx.r
        du = self.omega * (-sigma_m - u_l1)
        return {"u_l1": u_l1, "f_hat_l1": sigma_m}, (dx_hat, du)
