"""Model reference adaptive control with a linear-in-parameters regressor and projection (kind ``mrac``).

For the matched uncertainty ``f(x_p) ~ Theta^T Phi(x_p)`` (Lavretsky and Wise, *Robust and
Adaptive Control*, Springer 2013, ch. 9 and 11; the direct MRAC law with the baseline LQR
and the reference model of docs/method.md section 1):

    Phi      = [x_p; 1; chosen nonlinear features of x_p]          (n_phi)
    u_mrac   = -Theta_hat^T Phi,     f_hat_mrac = Theta_hat^T Phi   (m)
    Theta'   = Proj(Theta_hat, Gamma Phi e^T P B)                   (n_phi x m)

``Proj`` is the smooth projection operator, column by column: with
``g(theta) = ((1 + eps) |theta|^2 - theta_max^2) / (eps theta_max^2)``,
``Proj(theta, y) = y - g(theta) (grad g grad g^T / |grad g|^2) y`` where ``g > 0`` and
``y^T grad g > 0``, else ``y``.  It acts from ``|theta| = theta_max / sqrt(1 + eps)`` on and keeps
``|theta| <= theta_max`` (``g <= 1``).

The features are expressions of the state names (the safe expression language of the
uncertainty schedules), e.g. ``["alpha*q", "abs(alpha)*q"]``.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import numpy as np
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac._strict import StrictModel
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import BuildContext, Component, Context, require_design, validated
from lstmac.core.signals import Role
from lstmac.core.uncertainty import ExpressionFunction

__all__ = ["MRAC", "MRACConfig", "projection", "MAX_EVERY"]

#: The largest "every N steps" of the discrete laws (cl-mrac, deep-mrac): 10^9 steps is 116 days
#: at dt = 0.01 s, past any run; larger counts would overflow the loop's integer step counter.
MAX_EVERY = 10**9


class MRACConfig(StrictModel):
    """Settings of the MRAC (``[controller.mrac]``)."""

    gamma: float = Field(10.0, gt=0, description="adaptation rate Gamma (times I; default 10, the paper's ANN rate)")
    features: list[str] = Field(
        default_factory=list, description="nonlinear features of the state names added to [x_p; 1] (default none)"
    )
    theta_max: float = Field(10.0, gt=0, description="projection bound on each column of Theta (default 10)")
    epsilon: float = Field(0.1, gt=0, le=1, description="projection tolerance (default 0.1)")


def projection(theta: Array, y: Array, theta_max: float, eps: float) -> Array:
    """The smooth projection operator applied to each column of ``theta`` and ``y`` (n_phi x m)."""
    sq = jnp.sum(theta * theta, axis=0)  # (m,)
    g = ((1.0 + eps) * sq - theta_max**2) / (eps * theta_max**2)
    grad = 2.0 * (1.0 + eps) / (eps * theta_max**2) * theta  # (n_phi, m)
    gy = jnp.sum(grad * y, axis=0)
    gg = jnp.sum(grad * grad, axis=0)
    active = (g > 0) & (gy > 0)
    correction = grad * (gy * g / jnp.where(gg > 0, gg, 1.0))
    return jnp.where(active[None, :], y - correction, y)


class MRAC(Component):
    """Direct MRAC with a linear-in-parameters regressor and projection (see the module docstring).

    Arguments:
        design: the closed-loop design (for P B and the sizes).
        gamma: adaptation rate (scalar, times I).
        features: extra regressor entries, expressions of the plant's state names.
        theta_max, epsilon: the projection's bound and tolerance.
    """

    kind: ClassVar[str] = "mrac"
    Config: ClassVar[type[BaseModel]] = MRACConfig

    PB: Array
    gamma: Array
    theta_max: float = eqx.field(static=True)
    epsilon: float = eqx.field(static=True)
    features: ExpressionFunction | None = eqx.field(static=True)
    n_p: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    n_phi: int = eqx.field(static=True)

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        gamma: float = 10.0,
        features: tuple[str, ...] | list[str] = (),
        theta_max: float = 10.0,
        epsilon: float = 0.1,
    ) -> None:
        owner = type(self).__name__
        design = require_design(design, owner)
        if isinstance(features, str):
            raise ConfigError(f"{owner} features must be a list of expressions, got the string {features!r}")
        c = validated(
            MRACConfig,
            f"{owner} ({self.kind})",
            {"gamma": gamma, "features": features, "theta_max": theta_max, "epsilon": epsilon},
        )
        self.PB = jnp.asarray(design.P @ design.B)
        self.gamma = jnp.asarray(float(c.gamma))
        self.theta_max = float(c.theta_max)
        self.epsilon = float(c.epsilon)
        self.n_p, self.m = design.plant.n_p, design.plant.m
        feats = tuple(c.features)
        self.features = (
            ExpressionFunction(feats, tuple(design.plant.state_names), where="MRAC feature") if feats else None
        )
        self.n_phi = self.n_p + 1 + len(feats)

    @classmethod
    def from_config(cls, config: MRACConfig, build: BuildContext) -> MRAC:
        return cls(
            build.design,
            gamma=config.gamma,
            features=config.features,
            theta_max=config.theta_max,
            epsilon=config.epsilon,
        )

    def check(self, design: ClosedLoopDesign) -> None:
        if (self.n_p, self.m) != (design.plant.n_p, design.plant.m) or not np.allclose(
            np.asarray(self.PB), design.P @ design.B, rtol=1e-12, atol=1e-15
        ):
            raise ConfigError("this MRAC was built for another design: build it with MRAC(design) of the same design")

    def signal_roles(self) -> dict[str, Role]:
        """``u_mrac`` (CONTROL), ``f_hat_mrac`` (ESTIMATE), and the estimate ``theta_mrac`` (INTERNAL,
        Theta_hat flattened row-major)."""
        return {"u_mrac": Role.CONTROL, "f_hat_mrac": Role.ESTIMATE, "theta_mrac": Role.INTERNAL}

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        return (self.n_phi * self.m,) if name == "theta_mrac" else (m,)

    def regressor(self, x_p: Array, t: Array) -> Array:
        """Phi = [x_p; 1; features(x_p)]."""
        parts = [x_p, jnp.ones(1)]
        if self.features is not None:
            parts.append(self.features(x_p, t))
        return jnp.concatenate(parts)

    def init(self, key: Array) -> tuple[Array, None]:
        return jnp.zeros((self.n_phi, self.m)), None

    def evaluate(self, cont: Array, disc: None, ctx: Context) -> tuple[dict[str, Array], Array]:
        theta = cont
        phi = self.regressor(ctx.x_p, ctx.t)
        f_hat = theta.T @ phi
        y = self.gamma * jnp.outer(phi, ctx.e @ self.PB)  # Gamma Phi e^T P B
        return (
            {"u_mrac": -f_hat, "f_hat_mrac": f_hat, "theta_mrac": theta.reshape(-1)},
            projection(theta, y, self.theta_max, self.epsilon),
        )
