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
point is a candidate if its regressor differs from the last recorded one by at least
``min_change`` relative to its norm (the paper's criterion for a new point).  Two ways to keep
the ``stack_size`` points (``selection``):

* ``"svd"``: the singular-value-maximising selection of Chowdhary and Johnson, "A singular
  value maximizing data recording algorithm for concurrent learning", ACC 2011: candidates fill
  the stack; once it is full, a candidate replaces the recorded point whose replacement raises
  the least singular value of the stack ``Z = [Phi_1 .. Phi_p]`` the most, and only if it raises
  it;
* ``"fifo"``: a cyclic stack, the oldest point replaced (the earlier implementation).

The estimate converges to the ideal parameters without persistent excitation when the
uncertainty is in the span of the regressor *and* the stack has full rank (the rank condition
``rank Z = n_phi`` of the 2010 paper); with ``rank_check`` the recorded term acts only once the
stack's least singular value exceeds ``rank_tol`` times its largest (before, the law is the plain
MRAC's).  The least singular value is recorded as ``sigma_min_clmrac``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar, Literal

import equinox as eqx
import numpy as np
from pydantic import BaseModel, Field

from lstmac._jax import Array, jax, jnp
from lstmac.controllers.mrac import MAX_EVERY, MRAC, MRACConfig, projection
from lstmac.core.component import BuildContext, Context, check_step, require_design, validated
from lstmac.core.signals import Role

if TYPE_CHECKING:
    from lstmac.core.baseline import ClosedLoopDesign

__all__ = ["ConcurrentLearningMRAC", "CLMRACConfig"]


class CLMRACConfig(MRACConfig):
    """Settings of the concurrent-learning MRAC (``[controller.cl-mrac]``)."""

    gamma_c: float = Field(1.0, ge=0, description="weight of the recorded data in the update (default 1)")
    stack_size: int = Field(20, ge=1, le=1000, description="recorded points p (default 20, at most 1000)")
    record_every: int = Field(
        10, ge=1, le=MAX_EVERY, description="look at a new point every N steps (default 10: 0.1 s at dt = 0.01)"
    )
    min_change: float = Field(
        0.02, ge=0, description="record it only if |Phi - Phi_last| / |Phi| is at least this (default 0.02)"
    )
    selection: Literal["fifo", "svd"] = Field(
        "fifo",
        description="which points the stack keeps: fifo (the oldest "
        "goes) or svd (Chowdhary and Johnson 2011: the least singular value "
        "of the stack is raised)",
    )
    rank_check: bool = Field(False, description="use the recorded term only once the stack has full rank")
    rank_tol: float = Field(1e-3, gt=0, lt=1, description="full rank: least / largest singular value above this")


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
    selection: str = eqx.field(static=True, default="fifo")
    rank_check: bool = eqx.field(static=True, default=False)
    rank_tol: float = eqx.field(static=True, default=1e-3)

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        dt: float = 0.01,
        gamma_c: float = 1.0,
        stack_size: int = 20,
        record_every: int = 10,
        min_change: float = 0.02,
        selection: str = "fifo",
        rank_check: bool = False,
        rank_tol: float = 1e-3,
        **mrac: Any,
    ) -> None:
        owner = type(self).__name__
        design = require_design(design, owner)
        c = validated(
            CLMRACConfig,
            f"{owner} ({self.kind})",
            {
                "gamma_c": gamma_c,
                "stack_size": stack_size,
                "record_every": record_every,
                "min_change": min_change,
                "selection": selection,
                "rank_check": rank_check,
                "rank_tol": rank_tol,
                **mrac,
            },
        )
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
        self.selection = str(c.selection)
        self.rank_check = bool(c.rank_check)
        self.rank_tol = float(c.rank_tol)

    @classmethod
    def from_config(cls, config: CLMRACConfig, build: BuildContext) -> ConcurrentLearningMRAC:
        return cls(
            build.design,
            dt=build.dt,
            gamma=config.gamma,
            features=config.features,
            theta_max=config.theta_max,
            epsilon=config.epsilon,
            gamma_c=config.gamma_c,
            stack_size=config.stack_size,
            record_every=config.record_every,
            min_change=config.min_change,
            selection=config.selection,
            rank_check=config.rank_check,
            rank_tol=config.rank_tol,
        )

    def sample_time(self) -> float:
        """The step of the model error's finite difference."""
        return self.dt

    def signal_roles(self) -> dict[str, Role]:
        roles = dict(super().signal_roles())
        if self.selection == "svd" or self.rank_check:
            roles["sigma_min_clmrac"] = Role.INTERNAL
        return roles

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        return () if name == "sigma_min_clmrac" else super().signal_shape(name, m)

    def init(self, key: Array) -> tuple[Array, tuple]:
        n = self.A.shape[0]
        stack = (jnp.zeros((self.stack_size, self.n_phi)), jnp.zeros((self.stack_size, self.m)), jnp.asarray(0))
        if self.selection == "svd" or self.rank_check:
            # the last recorded regressor, and whether the recorded term acts (the rank condition)
            stack = (*stack, jnp.zeros(self.n_phi), jnp.asarray(0.0), jnp.asarray(0.0 if self.rank_check else 1.0))
        return jnp.zeros((self.n_phi, self.m)), (jnp.zeros(n), jnp.zeros(self.B_m.shape[1]), stack)

    def model_error(self, x_prev: Array, x: Array, u_prev: Array, r: Array) -> tuple[Array, Array]:
        """``(x_mid, f)`` estimated from two measured states one step apart."""
        x_mid = 0.5 * (x + x_prev)
        xdot = (x - x_prev) / self.dt
        return x_mid, self.B_pinv @ (xdot - self.A @ x_mid - self.B_m @ r) - u_prev

    def sample(self, cont: Array, disc: tuple, ctx: Context) -> tuple:
        x_prev, r_prev, stack = disc
        x_mid, f = self.model_error(x_prev, ctx.x, ctx.u_prev, r_prev)  # over the step that just ended
        phi = self.regressor(x_mid[: self.n_p], ctx.t)
        if len(stack) == 3:
            return ctx.x, ctx.r, self._fifo(stack, phi, f, ctx)
        return ctx.x, ctx.r, self._svd(stack, phi, f, ctx)

    def _candidate(self, phi: Array, last: Array, count: Array, ctx: Context) -> Array:
        new = (count == 0) | (jnp.linalg.norm(phi - last) >= self.min_change * jnp.linalg.norm(phi))
        return (ctx.step > 0) & (ctx.step % self.record_every == 0) & new

    def _fifo(self, stack: tuple, phi: Array, f: Array, ctx: Context) -> tuple:
        phis, fs, count = stack
        slot = count % self.stack_size
        last = phis[(count + self.stack_size - 1) % self.stack_size]
        record = self._candidate(phi, last, count, ctx)
        phis = jnp.where(record, phis.at[slot].set(phi), phis)
        fs = jnp.where(record, fs.at[slot].set(f), fs)
        count = jnp.where(record, count + 1, count)
        return phis, fs, count

    def _svd(self, stack: tuple, phi: Array, f: Array, ctx: Context) -> tuple:
        phis, fs, count, last, _, _ = stack
        p = self.stack_size
        record = self._candidate(phi, last, count, ctx)
        if self.selection == "svd":
            full = count >= p
            gram = phis.T @ phis
            # the least eigenvalue of Z^T Z with point j replaced by the candidate, for every j
            swapped = gram[None] - phis[:, :, None] * phis[:, None, :] + jnp.outer(phi, phi)[None]
            least = jax.vmap(lambda g: jnp.linalg.eigvalsh(g)[0])(swapped)
            j = jnp.argmax(least)
            better = least[j] > jnp.linalg.eigvalsh(gram)[0]
            slot = jnp.where(full, j, count)
            record = record & (~full | better)
            count_new = jnp.minimum(count + 1, p)
        else:
            slot = count % p
            count_new = count + 1
        phis = jnp.where(record, phis.at[slot].set(phi), phis)
        fs = jnp.where(record, fs.at[slot].set(f), fs)
        count = jnp.where(record, count_new, count)
        last = jnp.where(record, phi, last)
        eig = jnp.linalg.eigvalsh(phis.T @ phis)
        sigma_min = jnp.sqrt(jnp.maximum(eig[0], 0.0))
        full_rank = sigma_min > self.rank_tol * jnp.sqrt(jnp.maximum(eig[-1], 1e-300))
        active = jnp.where(self.rank_check, full_rank.astype(jnp.float64), 1.0)
        return phis, fs, count, last, sigma_min, active

    def evaluate(self, cont: Array, disc: tuple, ctx: Context) -> tuple[dict[str, Array], Array]:
        theta = cont
        _, _, stack = disc
        phis, fs, count = stack[:3]
        phi = self.regressor(ctx.x_p, ctx.t)
        f_hat = theta.T @ phi
        filled = (jnp.arange(self.stack_size) < count)[:, None]
        eps = jnp.where(filled, phis @ theta - fs, 0.0)  # (p, m)
        n_filled = jnp.maximum(jnp.minimum(count, self.stack_size), 1)
        # the recorded term is averaged over the stack, so gamma_c does not scale with its size
        recorded = (phis.T @ eps) / n_filled
        out = {"u_mrac": -f_hat, "f_hat_mrac": f_hat, "theta_mrac": theta.reshape(-1)}
        if len(stack) > 3:
            recorded = stack[5] * recorded  # the rank condition
            out["sigma_min_clmrac"] = stack[4]
        y = self.gamma * (jnp.outer(phi, ctx.e @ self.PB) - self.gamma_c * recorded)
        return out, projection(theta, y, self.theta_max, self.epsilon)
