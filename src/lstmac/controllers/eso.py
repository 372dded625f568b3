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
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac._strict import StrictModel
from lstmac.controllers._observer import CurrentEstimator, Nominal
from lstmac.core.component import BuildContext, check_step, require_design, validated

if TYPE_CHECKING:
    from lstmac.core.baseline import ClosedLoopDesign

__all__ = ["ExtendedStateObserver", "ESOConfig", "eso_gains", "error_matrix"]


class ESOConfig(StrictModel):
    """Settings of the extended-state observer (``[controller.eso]``)."""

    bandwidth: float = Field(
        30.0,
        gt=0,
        description="observer bandwidth omega_o in rad/s (default 30): every pole "
        "of the discrete observer at exp(-omega_o dt)",
    )
    position: Literal["measured", "modelled"] = Field(
        "measured",
        description="the actuator position over the last step: the position sensor's (measured, "
        "default) or the controller's model of the actuator driven by its own commands "
        "(modelled)",
    )


def eso_gains(nom: Nominal, bandwidth: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``(L1, L2)`` that put every pole of the observer's error at ``exp(-bandwidth dt)``."""
    beta = math.exp(-bandwidth * dt)
    try:
        with np.errstate(all="raise"):
            Phi_inv = np.linalg.inv(nom.Phi)
            H = Phi_inv @ nom.Gamma
            L1 = np.eye(nom.Phi.shape[0]) - beta**2 * Phi_inv
            L2 = (1.0 - beta) ** 2 * np.linalg.pinv(H) @ Phi_inv
    except (np.linalg.LinAlgError, FloatingPointError) as exc:
        raise ConfigError(
            f"the ESO's gains at dt = {dt:g} s cannot be computed (e^(A dt) is numerically "
            f"singular: the step is far too long): {exc}"
        ) from None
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


class ExtendedStateObserver(CurrentEstimator):
    """The model-aided linear extended-state observer (see the module docstring).

    Arguments:
        design: the closed-loop design (A, B, B_m).
        dt: the observer's step (the simulation step).
        bandwidth, position: as in :class:`ESOConfig`.
    """

    kind: ClassVar[str] = "eso"
    Config: ClassVar[type[BaseModel]] = ESOConfig
    tag: ClassVar[str] = "eso"

    bandwidth: Array  # an array, not static: a tuning search compiles the loop once

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        dt: float = 0.01,
        bandwidth: float = 30.0,
        position: str = "measured",
    ) -> None:
        design = require_design(design, "ExtendedStateObserver")
        cfg = validated(ESOConfig, "ExtendedStateObserver (eso)", {"bandwidth": bandwidth, "position": position})
        dt = check_step(dt, "ExtendedStateObserver")
        nom = self._set_nominal(design, dt, cfg.position)
        L1, L2 = eso_gains(nom, cfg.bandwidth, dt)
        self.L = jnp.asarray(np.vstack([L1, L2]))
        self.bandwidth = jnp.asarray(float(cfg.bandwidth))

    @classmethod
    def from_config(cls, config: ESOConfig, build: BuildContext) -> ExtendedStateObserver:
        return cls(build.design, dt=build.dt, bandwidth=config.bandwidth, position=config.position)

    def summary(self) -> dict[str, Any]:
        return {"kind": self.kind, "bandwidth": float(self.bandwidth), "position": self.position, "dt": self.dt}
