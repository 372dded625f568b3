"""Concurrent-learning MRAC (kind ``cl-mrac``): MRAC plus a recorded data stack in the update.

Chowdhary and Johnson, "Concurrent learning for convergence in adaptive control without
persistency of excitation", IEEE CDC 2010.  The regressor, projection and baseline are those
of :mod:`lstmac.controllers.mrac`; the update adds the errors of the current estimate on
``p`` recorded points:

    Theta' = Proj(Theta_hat, Gamma (Phi e^T P B - gamma_c mean_j Phi_j eps_j^T)),
    eps_j  = Theta_hat^T Phi_j - f_j

The model error f_j at a recorded point comes from the measured state, as it would on an
aircraft: ``f_j = B^+ ((x_k - x_{k-1}) / dt - A x_mid - B_m r) - u_{k-1}`` over the last
step (midpoint state, the input the actuator applied).  Every ``record_every`` steps a
point is recorded, into a cyclic stack of ``stack_size`` points, if its regressor differs
from the last recorded one by at least ``min_change`` relative to its norm (the paper's
criterion for a new point, so that steady flight does not overwrite the excited points;
the later singular-value-maximising selection is not implemented).  Unlike the
plain MRAC, the estimate converges to the true parameters when the uncertainty is in the
span of the regressor, without persistent excitation.
"""

from __future__ import annotations

from typing import Any, ClassVar

import equinox as eqx
import numpy as np
from pydantic import BaseModel, Field

from .._jax import Array, jnp
from ._base import BuildContext, Context, check_step, require_design, validated
from .mrac import MAX_EVERY, MRAC, MRACConfig, projection

__all__ = ["ConcurrentLearningMRAC", "CLMRACConfig"]


class CLMRACConfig(MRACConfig):
    """Settings of the concurrent-learning MRAC (``[controller.cl-mrac]``)."""

    gamma_c: float = Field(1.0, ge=0, description="weight of the recorded data in the update (default 1)")
    stack_size: int = Field(20, ge=1, le=1000, description="recorded points p (default 20, at most 1000)")
    record_every: int = Field(10, ge=1, le=MAX_EVERY, description="look at a new point every N steps (default 10: "
                                                                  "0.1 s at dt = 0.01)")
    min_change: float = Field(0.02, ge=0, description="record it only if |Phi - Phi_last| / |Phi| is at least this "
                                                      "(default 0.02)")


class ConcurrentLearningMRAC(MRAC):
    """MRAC with concurrent learning (see the module docstring)."""

    kind: ClassVar[str] = "cl-mrac"
    Config: ClassVar[type[BaseModel]] = CLMRACConfig

    A: Array
    B: Array
    B_m: Array
    B_pinv: Array
    gamma_c: Array
    dt: float = eqx.field(static=True)
    stack_size: int = eqx.field(static=True)
    record_every: int = eqx.field(static=True)
    min_change: float = eqx.field(static=True)

    def __init__(self, design: Any = None, *, dt: float = 0.01, gamma_c: float = 1.0, stack_size: int = 20,
                 record_every: int = 10, min_change: float = 0.02, **mrac: Any) -> None:
        owner = type(self).__name__
        require_design(design, owner)
        c = validated(CLMRACConfig, f"{owner} ({self.kind})", {"gamma_c": gamma_c, "stack_size": stack_size,
                                            "record_every": record_every, "min_change": min_change, **mrac})
        dt = check_step(dt, owner)
        super().__init__(design, **mrac)
        self.A = jnp.asarray(design.A)
        self.B = jnp.asarray(design.B)
        self.B_m = jnp.asarray(design.B_m)
        self.B_pinv = jnp.asarray(np.linalg.pinv(design.B))
        self.gamma_c = jnp.asarray(float(c.gamma_c))
        self.dt = dt
        self.stack_size = int(c.stack_size)
        self.record_every = int(c.record_every)
        self.min_change = float(c.min_change)

    @classmethod
    def from_config(cls, config: CLMRACConfig, build: BuildContext) -> ConcurrentLearningMRAC:
        return cls(build.design, dt=build.dt, gamma=config.gamma, features=config.features,
                   theta_max=config.theta_max, epsilon=config.epsilon, gamma_c=config.gamma_c,
                   stack_size=config.stack_size, record_every=config.record_every, min_change=config.min_change)

    def sample_time(self) -> float:
        """The step of the model error's finite difference."""
        return self.dt

    def init(self, key: Array) -> tuple[Array, tuple]:
        n = self.A.shape[0]
        stack = (jnp.zeros((self.stack_size, self.n_phi)), jnp.zeros((self.stack_size, self.m)),
                 jnp.asarray(0))
        return jnp.zeros((self.n_phi, self.m)), (jnp.zeros(n), jnp.zeros(self.B_m.shape[1]), stack)

    def model_error(self, x_prev: Array, x: Array, u_prev: Array, r: Array) -> tuple[Array, Array]:
        """``(x_mid, f)`` estimated from two measured states one step apart."""
        x_mid = 0.5 * (x + x_prev)
        xdot = (x - x_prev) / self.dt
        return x_mid, self.B_pinv @ (xdot - self.A @ x_mid - self.B_m @ r) - u_prev

    def sample(self, cont: Array, disc: tuple, ctx: Context) -> tuple:
        x_prev, r_prev, (phis, fs, count) = disc
        x_mid, f = self.model_error(x_prev, ctx.x, ctx.u_prev, r_prev)   # over the step that just ended
        phi = self.regressor(x_mid[:self.n_p], ctx.t)
        slot = count % self.stack_size
        last = phis[(count + self.stack_size - 1) % self.stack_size]
        new = (count == 0) | (jnp.linalg.norm(phi - last) >= self.min_change * jnp.linalg.norm(phi))
        record = (ctx.step > 0) & (ctx.step % self.record_every == 0) & new
        phis = jnp.where(record, phis.at[slot].set(phi), phis)
        fs = jnp.where(record, fs.at[slot].set(f), fs)
        count = jnp.where(record, count + 1, count)
        return ctx.x, ctx.r, (phis, fs, count)

    def evaluate(self, cont: Array, disc: tuple, ctx: Context) -> tuple[dict[str, Array], Array]:
        theta = cont
        _, _, (phis, fs, count) = disc
        phi = self.regressor(ctx.x_p, ctx.t)
        f_hat = theta.T @ phi
        filled = (jnp.arange(self.stack_size) < count)[:, None]
        eps = jnp.where(filled, phis @ theta - fs, 0.0)                 # (p, m)
        n_filled = jnp.maximum(jnp.minimum(count, self.stack_size), 1)
        # the recorded term is averaged over the stack, so gamma_c does not scale with its size
        y = self.gamma * (jnp.outer(phi, ctx.e @ self.PB) - self.gamma_c * (phis.T @ eps) / n_filled)
        return ({"u_mrac": -f_hat, "f_hat_mrac": f_hat, "theta_mrac": theta.reshape(-1)},
                projection(theta, y, self.theta_max, self.epsilon))
