"""A model-aided linear extended-state observer (kind ``eso``), the estimator of active disturbance
rejection control, cancelling its estimate of f.

Gao, "Scaling and bandwidth-parameterization based controller tuning", ACC 2003 (the observer's
poles all at one bandwidth omega_o); Han, "From PID to active disturbance rejection control", IEEE
Trans. Industrial Electronics 56(3), 2009 (the total disturbance as an extended state); Miklosovic,
Radke and Gao, "Discrete implementation and generalization of the extended state observer", ACC
2006 (the discrete current-estimator form).  The observer is model-aided: it extends the nominal
plant over one step (:mod:`lstmac.controllers._observer`) by the matched uncertainty, modelled as
constant over a step, ``z = [x_hat; f_hat]``:

    prediction   x_pred = Phi x_hat + Gamma (a_(k-1) + f_hat) + Gamma_m r_(k-1),   f_pred = f_hat
    correction   x_hat = x_pred + L1 (x_k - x_pred),   f_hat = f_pred + L2 (x_k - x_pred)
    output       u_eso = -f_hat (held over the step),  f_hat_eso = f_hat

with ``a_(k-1)`` the actuator position over the last step (``position``, as for ``indi``) and the
closed-form gains that put every observer pole at ``beta = exp(-omega_o dt)``:

    L1 = I - beta^2 Phi^-1,   L2 = (1 - beta)^2 pinv(H) Phi^-1,   H = Phi^-1 Gamma

**Derivation.**  With ``e_x = x - x_hat`` and ``e_f = f - f_hat`` (f constant) the innovation is
``x_k - x_pred = Phi e_x + Gamma e_f``, so

    e_x+ = (I - L1)(Phi e_x + Gamma e_f) = beta^2 (e_x + H e_f)
    e_f+ = e_f - L2 (Phi e_x + Gamma e_f) = e_f - (1 - beta)^2 (pinv(H) e_x + e_f)

Split ``e_x = H w + v`` with ``pinv(H) v = 0`` (v orthogonal to the range of H); then

    w+ = beta^2 (w + e_f),   e_f+ = -(1 - beta)^2 w + (1 - (1 - beta)^2) e_f,   v+ = beta^2 v

The (w, e_f) block has trace ``beta^2 + 1 - (1 - beta)^2 = 2 beta`` and determinant
``beta^2 (1 - (1 - beta)^2) + beta^2 (1 - beta)^2 = beta^2``: characteristic polynomial
``(z - beta)^2`` for each of the m inputs (a double, defective root), and the n - m directions of v
decay as ``beta^2``.  As ``omega_o -> inf`` (``beta -> 0``) ``x_hat = x_k`` and
``f_hat_k = f_hat_(k-1) + pinv(H) Phi^-1 (x_k - Phi x_(k-1) - Gamma (a_(k-1) + f_hat_(k-1)) - Gamma_m r_(k-1))``,
a left inverse of Gamma applied to the one-step model error: the one-step residual of ``indi``
without its filter.  ``omega_o`` is the one knob: lower is smoother and slower.

The first sample sets ``x_hat`` to the measured state and ``f_hat = 0`` (no correction); the
same held-input caveat as ``indi``'s applies (:mod:`lstmac.controllers._observer`).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, Literal, NamedTuple

import equinox as eqx
import numpy as np
from pydantic import BaseModel, Field

from .._errors import ConfigError
from .._jax import Array, jnp
from .._strict import StrictModel
from ..signals import Role
from ._base import BuildContext, Component, Context, LoopModel, check_step, require_design, validated
from ._observer import ActuatorModel, Nominal, PositionState, init_position, last_position

__all__ = ["ExtendedStateObserver", "ESOConfig", "eso_gains", "error_matrix", "EstimatorState", "current_estimate"]


class ESOConfig(StrictModel):
    """Settings of the extended-state observer (``[controller.eso]``)."""

    bandwidth: float = Field(30.0, gt=0, description="observer bandwidth omega_o in rad/s (default 30): every pole "
                                                     "of the discrete observer at exp(-omega_o dt)")
    position: Literal["measured", "modelled"] = Field(
        "measured", description="the actuator position over the last step: the position sensor's (measured, "
                                "default) or the controller's model of the actuator driven by its own commands "
                                "(modelled)")


def eso_gains(nom: Nominal, bandwidth: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(L1, L2)`` that put every pole of the observer's error at ``exp(-bandwidth dt)``."""
    beta = math.exp(-bandwidth * dt)
    try:
        with np.errstate(all="raise"):
            Phi_inv = np.linalg.inv(nom.Phi)
            H = Phi_inv @ nom.Gamma
            L1 = np.eye(nom.Phi.shape[0]) - beta ** 2 * Phi_inv
            L2 = (1.0 - beta) ** 2 * np.linalg.pinv(H) @ Phi_inv
    except (np.linalg.LinAlgError, FloatingPointError) as exc:
        raise ConfigError(f"the ESO's gains at dt = {dt:g} s cannot be computed (e^(A dt) is numerically "
                          f"singular: the step is far too long): {exc}") from None
    if not (np.all(np.isfinite(L1)) and np.all(np.isfinite(L2))):
        raise ConfigError(f"the ESO's gains at dt = {dt:g} s are not finite: the step is far too long")
    return L1, L2


def error_matrix(nom: Nominal, L: np.ndarray) -> np.ndarray:
    """The matrix of the estimation error ``[e_x; e_f]`` of a current estimator with gain ``L`` (n + m, n)
    for a constant f: ``e+ = (I - L C) F e``, ``F = [[Phi, Gamma], [0, I]]``, ``C = [I, 0]``."""
    n, m = nom.Gamma.shape
    F = np.block([[nom.Phi, nom.Gamma], [np.zeros((m, n)), np.eye(m)]])
    C = np.hstack([np.eye(n), np.zeros((n, m))])
    return (np.eye(n + m) - L @ C) @ F


class EstimatorState(NamedTuple):
    """The discrete state of a current estimator of ``[x; f]`` (after the sample at step k)."""

    z: Array             # [x_hat; f_hat] (n + m,)
    r_prev: Array        # r_k (s,)
    last_cmd: Array      # u_bl,k + u_k: the command sent (m,)
    position: PositionState


def init_estimator(act: ActuatorModel, n: int, m: int, s: int) -> EstimatorState:
    return EstimatorState(jnp.zeros(n + m), jnp.zeros(s), jnp.zeros(m), init_position(act, m))


def current_estimate(comp: Any, disc: EstimatorState, ctx: Context) -> EstimatorState:
    """One step of the current estimator of ``comp`` (its Phi, Gamma, Gamma_m, gain L (n + m, n),
    actuator model ``act`` and ``position``): predict over the last step, correct with the measured
    state.  The first sample starts from the measured state and ``f_hat = 0``."""
    n = comp.Phi.shape[0]
    p, _, _, pos = last_position(comp.act, comp.position, disc.position, disc.last_cmd, ctx)
    x_hat, f_hat = disc.z[:n], disc.z[n:]
    x_pred = comp.Phi @ x_hat + comp.Gamma @ (p + f_hat) + comp.Gamma_m @ disc.r_prev
    z = jnp.concatenate([x_pred, f_hat]) + comp.L @ (ctx.x - x_pred)
    z = jnp.where(ctx.step == 0, jnp.concatenate([ctx.x, jnp.zeros_like(f_hat)]), z)
    return EstimatorState(z, ctx.r, ctx.u_bl - z[n:], pos)


class ExtendedStateObserver(Component):
    """The model-aided linear extended-state observer (see the module docstring).

    Arguments:
        design: the closed-loop design (A, B, B_m).
        dt: the observer's step (the simulation step).
        bandwidth, position: as in :class:`ESOConfig`.
    """

    kind: ClassVar[str] = "eso"
    Config: ClassVar[type[BaseModel]] = ESOConfig

    Phi: Array
    Gamma: Array
    Gamma_m: Array
    L: Array
    A: Array
    act: ActuatorModel
    dt: float = eqx.field(static=True)
    bandwidth: Array         # an array, not static: a tuning search compiles the loop once
    position: str = eqx.field(static=True)

    def __init__(self, design: Any = None, *, dt: float = 0.01, bandwidth: float = 30.0,
                 position: str = "measured") -> None:
        require_design(design, "ExtendedStateObserver")
        cfg = validated(ESOConfig, "ExtendedStateObserver (eso)", {"bandwidth": bandwidth, "position": position})
        dt = check_step(dt, "ExtendedStateObserver")
        nom = Nominal.of(design, dt)
        L1, L2 = eso_gains(nom, cfg.bandwidth, dt)
        self.Phi, self.Gamma, self.Gamma_m = jnp.asarray(nom.Phi), jnp.asarray(nom.Gamma), jnp.asarray(nom.Gamma_m)
        self.L = jnp.asarray(np.vstack([L1, L2]))
        self.A = jnp.asarray(design.A)
        self.act = ActuatorModel.ideal(design.plant.m, dt)
        self.dt = dt
        self.bandwidth = jnp.asarray(float(cfg.bandwidth))
        self.position = str(cfg.position)

    @classmethod
    def from_config(cls, config: ESOConfig, build: BuildContext) -> ExtendedStateObserver:
        return cls(build.design, dt=build.dt, bandwidth=config.bandwidth, position=config.position)

    def attach(self, model: LoopModel) -> ExtendedStateObserver:
        return eqx.tree_at(lambda c: c.act, self, ActuatorModel.of(model, self.Gamma.shape[1]))

    def check(self, design: Any) -> None:
        if self.A.shape != design.A.shape or not np.allclose(np.asarray(self.A), design.A, rtol=1e-12):
            raise ConfigError("this ESO was built for another design: build it with ExtendedStateObserver(design)")

    def sample_time(self) -> float:
        """The step of the nominal model and of the observer's poles."""
        return self.dt

    def signal_roles(self) -> dict[str, Role]:
        return {"u_eso": Role.CONTROL, "f_hat_eso": Role.ESTIMATE}

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "bandwidth": float(self.bandwidth), "position": self.position, "dt": self.dt}

    def init(self, key: Array) -> tuple[None, EstimatorState]:
        n, m = self.Gamma.shape
        return None, init_estimator(self.act, n, m, self.Gamma_m.shape[1])

    def sample(self, cont: None, disc: EstimatorState, ctx: Context) -> EstimatorState:
        return current_estimate(self, disc, ctx)

    def evaluate(self, cont: None, disc: EstimatorState, ctx: Context) -> tuple[dict[str, Array], None]:
        f_hat = disc.z[self.Phi.shape[0]:]
        return {"u_eso": -f_hat, "f_hat_eso": f_hat}, None
