"""A Kalman-filter disturbance observer (kind ``kf-dob``): the steady-state Kalman filter of the
nominal plant extended by the matched uncertainty as a random walk, cancelling its estimate.

Kalman, "A new approach to linear filtering and prediction problems", Trans. ASME J. Basic
Engineering 82(1), 1960; the disturbance-observer-based control of Chen, Yang, Guo and Li,
"Disturbance-observer-based control and related methods - an overview", IEEE Trans. Industrial
Electronics 63(2), 2016 (sec. III: the uncertainty as an extended state of a known model, estimated
by an observer and cancelled through the matched input).  The model over one step
(:mod:`lstmac.controllers._observer`), ``z = [x; f]``:

    x_k = Phi x_(k-1) + Gamma (a_(k-1) + f_(k-1)) + Gamma_m r_(k-1) + w_x,   Cov w_x = Q_x = state_noise^2 dt I
    f_k = f_(k-1) + w_f,                                                  Cov w_f = Q_f = process_noise^2 dt I
    y_k = x_k + n_k,   R = diag(measurement_noise^2 for x_p, 1e-6 min(measurement_noise^2) for x_I)

The measurement is the full augmented state: the plant states with the sensors' noise, and the
integrator state, which the controller computes itself (exact: its variance is a millionth of the
smallest plant state's, 1e-16 at the floor, small enough to be exact and large enough to keep
the Riccati equation well conditioned).  The gain is the steady state's, from the discrete algebraic Riccati equation for the
a-priori covariance, ``P = solve_discrete_are(F^T, C^T, Q, R)`` with ``F = [[Phi, Gamma], [0, I]]``,
``C = [I, 0]``, and ``K_f = P C^T (C P C^T + R)^-1``; the filter runs in the current-estimator
form of ``eso``:

    z_pred = F z_hat + [Gamma; 0] a_(k-1) + [Gamma_m; 0] r_(k-1),   z_hat = z_pred + K_f (x_k - C z_pred)
    u_kfdob = -f_hat (held over the step),   f_hat_kfdob = f_hat

``process_noise`` (the uncertainty's random-walk intensity, in the input's units per sqrt(s))
against the measurement noise sets the bandwidth: larger follows faster and passes more noise.
``measurement_noise`` defaults to the loop's sensors (their ``noise_std`` for the plant states,
given when the component is attached to the loop), else a floor of 1e-5 per state.  The filter is
the optimal linear estimator for this model only insofar as the noises were white: the ``real``
setting's sensor noise is band-limited (a first-order Gauss-Markov process), the uncertainty is no
random walk, and the plant's input inside a step is not held, so here it is a well-tuned linear
observer whose gains come from a Riccati equation rather than a pole placement.  ``a_(k-1)`` is the
actuator position over the last step (``position``, as for ``indi``); the first sample starts from
the measured state and ``f_hat = 0``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import equinox as eqx
import numpy as np
import scipy.linalg as sla
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac._strict import StrictModel
from lstmac.controllers._observer import CurrentEstimator, Nominal
from lstmac.core.component import BuildContext, LoopModel, check_step, require_design, validated

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from lstmac.core.baseline import ClosedLoopDesign

__all__ = [
    "KalmanDisturbanceObserver",
    "KFDOBConfig",
    "kalman_gain",
    "solve_dare",
    "MEASUREMENT_FLOOR",
    "INTEGRATOR_VARIANCE",
]

#: the measurement noise (std per plant state) when neither the config nor the loop's sensors give one
MEASUREMENT_FLOOR = 1e-5
#: the variance of the integrator state's "measurement" (the controller computes it exactly), as a share of
#: the smallest plant-state variance (1e-16 at the floor: practically exact; an absolute 1e-18 left the
#: Riccati equation too ill-conditioned to solve for wing rock at dt = 0.0025 and process_noise 1e3)
INTEGRATOR_VARIANCE = 1e-6


class KFDOBConfig(StrictModel):
    """Settings of the Kalman-filter disturbance observer (``[controller.kf-dob]``)."""

    process_noise: float = Field(
        1.0,
        gt=0,
        description="std of the random-walk uncertainty's increments per sqrt(s), in the input's units (default 1)",
    )
    state_noise: float = Field(
        1e-4, ge=0, description="std of the state model's process noise per sqrt(s) (default 1e-4)"
    )
    measurement_noise: list[float] | None = Field(
        None,
        description="std of each plant state's measurement noise (one per plant state); default: the loop's "
        "sensor noise, else 1e-5 per state",
    )
    position: Literal["measured", "modelled"] = Field(
        "measured",
        description="the actuator position over the last step: the position sensor's (measured, "
        "default) or the controller's model of the actuator driven by its own commands "
        "(modelled)",
    )


def solve_dare(
    a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray, *, tol: float = 1e-12, max_iter: int = 100
) -> np.ndarray:
    """The stabilising solution X of ``a^T X a - X - a^T X b (r + b^T X b)^-1 b^T X a + q = 0``:
    scipy's Schur method, and where it gives up (the measurement of the integrator state is nearly
    exact, so ``r`` spans ten decades or more and the pencil's reordering fails) the structure-preserving
    doubling algorithm (Chu, Fan, Lin and Wang 2004, "Structure-preserving algorithms for periodic
    discrete-time algebraic Riccati equations", Int. J. Control 77(8)), which converges
    quadratically wherever the stabilising solution exists:

        W = I + G_k H_k,  A_(k+1) = A_k W^-1 A_k,  G_(k+1) = G_k + A_k W^-1 G_k A_k^T,
        H_(k+1) = H_k + A_k^T H_k W^-1 A_k,   from A_0 = a, G_0 = b r^-1 b^T, H_0 = q;  H_k -> X.

    Arguments:
        a, b, q, r: as for ``scipy.linalg.solve_discrete_are``.
        tol: the doubling's relative change at which it stops.
        max_iter: the doublings before it gives up.

    Returns:
        X (symmetric).  Raises ``numpy.linalg.LinAlgError`` where neither method solves the
        equation (its residual checked).
    """
    try:
        return sla.solve_discrete_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError):
        pass
    eye = np.eye(a.shape[0])
    A, G, H = a.copy(), b @ np.linalg.solve(r, b.T), q.copy()
    for _ in range(max_iter):
        W = eye + G @ H
        AW = np.linalg.solve(W.T, A.T).T  # A W^-1
        A, G, H_new = AW @ A, G + AW @ G @ A.T, H + A.T @ H @ np.linalg.solve(W, A)
        done = np.linalg.norm(H_new - H) <= tol * max(1.0, np.linalg.norm(H_new))
        H = 0.5 * (H_new + H_new.T)
        if done:
            residual = a.T @ H @ a - H - a.T @ H @ b @ np.linalg.solve(r + b.T @ H @ b, b.T @ H @ a) + q
            if np.all(np.isfinite(residual)) and np.abs(residual).max() <= 1e-8 * max(1.0, np.abs(H).max()):
                return H
            break
    raise np.linalg.LinAlgError("neither the Schur method nor the doubling algorithm solves the Riccati equation")


def kalman_gain(
    nom: Nominal, n_p: int, dt: float, process_noise: float, state_noise: float, measurement_noise: np.ndarray
) -> np.ndarray:
    """The steady-state gain ``K_f`` (n + m, n) of the current estimator (see the module docstring)."""
    n, m = nom.Gamma.shape
    F = np.block([[nom.Phi, nom.Gamma], [np.zeros((m, n)), np.eye(m)]])
    C = np.hstack([np.eye(n), np.zeros((n, m))])
    Q = np.diag(np.concatenate([np.full(n, state_noise**2 * dt), np.full(m, process_noise**2 * dt)]))
    R = np.diag(
        np.concatenate(
            [
                np.asarray(measurement_noise, dtype=float) ** 2,
                np.full(n - n_p, INTEGRATOR_VARIANCE * float(np.min(measurement_noise)) ** 2),
            ]
        )
    )
    try:
        with np.errstate(all="raise"):
            P = solve_dare(F.T, C.T, Q, R)
            gain = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
        raise ConfigError(
            f"the Kalman filter's Riccati equation has no solution for these noise values "
            f"(process_noise {process_noise:g}, state_noise {state_noise:g}): {exc}"
        ) from None
    if not np.all(np.isfinite(gain)):
        raise ConfigError("the Kalman filter's gain is not finite for these noise values")
    return gain


class KalmanDisturbanceObserver(CurrentEstimator):
    """The Kalman-filter disturbance observer (see the module docstring).

    Arguments:
        design: the closed-loop design (A, B, B_m).
        dt: the filter's step (the simulation step).
        process_noise, state_noise, measurement_noise, position: as in :class:`KFDOBConfig`.
    """

    kind: ClassVar[str] = "kf-dob"
    Config: ClassVar[type[BaseModel]] = KFDOBConfig
    tag: ClassVar[str] = "kfdob"

    n_p: int = eqx.field(static=True)
    process_noise: Array  # arrays, not static: a tuning search compiles the loop once
    state_noise: Array
    measurement_noise: tuple[float, ...] | None = eqx.field(static=True)
    noise_used: tuple[float, ...] = eqx.field(static=True)

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        dt: float = 0.01,
        process_noise: float = 1.0,
        state_noise: float = 1e-4,
        measurement_noise: ArrayLike | None = None,
        position: str = "measured",
    ) -> None:
        design = require_design(design, "KalmanDisturbanceObserver")
        cfg = validated(
            KFDOBConfig,
            "KalmanDisturbanceObserver (kf-dob)",
            {
                "process_noise": process_noise,
                "state_noise": state_noise,
                "measurement_noise": measurement_noise,
                "position": position,
            },
        )
        dt = check_step(dt, "KalmanDisturbanceObserver")
        n_p = int(design.plant.n_p)
        meas = cfg.measurement_noise
        if meas is not None and (len(meas) != n_p or any(v <= 0 or not math.isfinite(v) for v in meas)):
            raise ConfigError(
                f"invalid KalmanDisturbanceObserver (kf-dob) arguments: measurement_noise: one positive "
                f"std per plant state ({n_p}), got {meas}"
            )
        nom = self._set_nominal(design, dt, cfg.position)
        self.n_p = n_p
        self.process_noise = jnp.asarray(float(cfg.process_noise))
        self.state_noise = jnp.asarray(float(cfg.state_noise))
        self.measurement_noise = None if meas is None else tuple(float(v) for v in meas)
        self.noise_used = self._noise(None)
        self.L = jnp.asarray(
            kalman_gain(nom, n_p, dt, float(cfg.process_noise), float(cfg.state_noise), np.asarray(self.noise_used))
        )

    def _noise(self, sensors: tuple[float, ...] | None) -> tuple[float, ...]:
        """The measurement noise of the plant states: the config's, else the sensors', else the floor
        (a state the sensors leave noiseless gets the floor too)."""
        if self.measurement_noise is not None:
            return self.measurement_noise
        if sensors is not None:
            std = np.broadcast_to(np.asarray(sensors, dtype=float), (self.n_p,))
            return tuple(float(max(v, MEASUREMENT_FLOOR)) for v in std)
        return (MEASUREMENT_FLOOR,) * self.n_p

    @classmethod
    def from_config(cls, config: KFDOBConfig, build: BuildContext) -> KalmanDisturbanceObserver:
        return cls(
            build.design,
            dt=build.dt,
            process_noise=config.process_noise,
            state_noise=config.state_noise,
            measurement_noise=config.measurement_noise,
            position=config.position,
        )

    def attach(self, model: LoopModel) -> KalmanDisturbanceObserver:
        out = super().attach(model)
        noise = self._noise(out.act.noise_std)
        if noise != self.noise_used:
            nom = Nominal.of(model.design, self.dt)
            gain = jnp.asarray(
                kalman_gain(
                    nom, self.n_p, self.dt, float(self.process_noise), float(self.state_noise), np.asarray(noise)
                )
            )
            out = eqx.tree_at(lambda c: c.L, out, gain)
            object.__setattr__(out, "noise_used", noise)  # a static field: the gain it was computed for
        return out

    def summary(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "process_noise": float(self.process_noise),
            "state_noise": float(self.state_noise),
            "measurement_noise": list(self.noise_used),
            "position": self.position,
            "dt": self.dt,
        }
