"""Deep model reference adaptive control (kind ``deep-mrac``): a deep network whose outer layer
adapts online by the MRAC law and whose inner layers learn from a replay buffer on a slower
time scale.

Joshi and Chowdhary, "Deep Model Reference Adaptive Control", IEEE CDC 2019 (arXiv 1909.08602);
Joshi, Virdi and Chowdhary, "Asynchronous deep model reference adaptive control", CoRL 2020.
The baseline LQR and the reference model are those of docs/method.md section 1.  The uncertainty model is
a network whose last layer is the MRAC weight matrix W:

    h_0 = s x_p,   h_l = tanh(A_l h_(l-1) + b_l)  (l = 1..L),   phi(x_p; theta) = [h_L; 1]   (n_phi)
    f_hat_dmrac = W^T phi(x_p; theta),   u_dmrac = -f_hat_dmrac                              (m)

Two time scales (the paper's "dual time-scale learning"):

* fast, continuous: the outer layer follows the MRAC law with the features held fixed,
  ``W' = Proj(W, Gamma phi e^T P B)``, with the smooth projection of :mod:`lstmac.controllers.mrac`
  (column-wise bound ``theta_max``).  W is the component's continuous state, integrated by the
  solver with the plant;
* slow, discrete: every ``record_every`` steps a pair ``(x_j, y_j)`` enters a cyclic replay buffer
  of ``buffer_size`` points, and every ``update_every`` steps (once the buffer holds
  ``min_points``) the inner layers take ``sgd_steps`` gradient steps on

      L(theta) = mean_j |W^T phi(x_j; theta) - y_j|^2 + weight_decay |theta|^2

  over the whole buffer or a random minibatch of ``batch_size``, with the *current* W as the
  network's last layer, held fixed: the paper's W is the last layer of the deep network, so the
  inner layers are fitted through it and W, which stays the online estimate, matches the new
  features (the authors' public code, github.com/girishvjoshi/DeepMRAC, instead trains a separate
  output layer with the inner ones and leaves W as it is; that variant is not implemented).

The targets y_j (``targets``):

* ``"model-error"`` (default): the model error from two measured states one step apart, as in
  :mod:`lstmac.controllers.cl_mrac` (whose helper is reused):
  ``y_j = B^+ ((x_k - x_(k-1)) / dt - A x_mid - B_m r) - u_(k-1)`` at the midpoint state ``x_mid``
  (it holds the step's first input, so it reads f plus half the input's change over the step);
* ``"generative"``: the paper's generative-network (D-MRGeN) labels, the current estimate
  ``y_j = W^T phi(x_j; theta)`` when the point is recorded (no state derivative needed; the
  authors' code records these).

A point is recorded only if its state differs from the last recorded one by ``min_change``
relative to its norm (the paper qualifies points by a kernel independence test and prunes the
buffer by singular-value maximisation; neither is implemented: the buffer is first in, first out).
Everything runs inside the jitted scan: the inner weights, the optimiser's state, the buffer and
a PRNG key are the discrete state, updated in :meth:`DeepMRAC.sample` once per step.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar, Literal

import equinox as eqx
import jax
import numpy as np
import optax
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jnp
from lstmac._strict import StrictModel
from lstmac.controllers.cl_mrac import ConcurrentLearningMRAC
from lstmac.controllers.mrac import MAX_EVERY, projection
from lstmac.controllers.networks._base import glorot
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

__all__ = ["DeepMRAC", "DeepMRACConfig", "features", "MAX_SGD_STEPS"]

#: The most gradient steps per update of the inner layers (each is a pass over the minibatch).
MAX_SGD_STEPS = 10_000

PyTree = Any


class DeepMRACConfig(StrictModel):
    """Settings of the deep MRAC (``[controller.deep-mrac]``)."""

    hidden: list[Annotated[int, Field(ge=1, le=1024)]] = Field(
        default_factory=lambda: [16, 16],
        min_length=1,
        max_length=8,
        description="sizes of the inner (tanh) layers (default [16, 16]); phi = [h_L; 1]",
    )
    input_scale: float = Field(1.0, gt=0, description="the network's input is input_scale * x_p (default 1)")
    gamma: float = Field(10.0, gt=0, description="MRAC rate Gamma of the outer layer W (times I; default 10)")
    theta_max: float = Field(10.0, gt=0, description="projection bound on each column of W (default 10)")
    epsilon: float = Field(0.1, gt=0, le=1, description="projection tolerance (default 0.1)")
    targets: Literal["model-error", "generative"] = Field(
        "model-error",
        description="buffer targets: the measured model error (default) or the current "
        "estimate W^T phi (the paper's generative network)",
    )
    buffer_size: int = Field(200, ge=1, le=100_000, description="replay buffer points (default 200)")
    record_every: int = Field(5, ge=1, le=MAX_EVERY, description="look at a new point every N steps (default 5)")
    min_change: float = Field(
        0.0, ge=0, description="record it only if |x - x_last| / |x| is at least this (default 0: always)"
    )
    update_every: int = Field(10, ge=1, le=MAX_EVERY, description="train the inner layers every N steps (default 10)")
    sgd_steps: int = Field(
        5,
        ge=0,
        le=MAX_SGD_STEPS,
        description=f"gradient steps per update (default 5; 0 freezes the inner layers; at most {MAX_SGD_STEPS})",
    )
    batch_size: int = Field(
        0,
        ge=0,
        le=100_000,
        description="minibatch size; 0 = the whole buffer (default; at most 100000, the largest buffer)",
    )
    min_points: int = Field(20, ge=1, description="train only once the buffer holds this many points (default 20)")
    optimizer: Literal["sgd", "adam"] = Field("adam", description="optimiser of the inner layers (default adam)")
    learning_rate: float = Field(3e-4, gt=0, description="its learning rate (default 3e-4)")
    weight_decay: float = Field(0.0, ge=0, description="L2 penalty on the inner weights (default 0)")
    clip_norm: float = Field(1.0, gt=0, description="gradient clipping at this global norm (default 1)")


def features(params: tuple, x_in: Array) -> Array:
    """phi = [h_L; 1] of the inner layers ``params = ((A_1, b_1), ..., (A_L, b_L))`` at one input."""
    h = x_in
    for A, b in params:
        h = jnp.tanh(A @ h + b)
    return jnp.concatenate([h, jnp.ones(1)])


class DeepMRAC(Component):
    """Deep MRAC (see the module docstring).

    Arguments:
        design: the closed-loop design (P B, A, B, B_m and the sizes).
        dt: the simulation step (for the model error).
        the rest: as in :class:`DeepMRACConfig`.
    """

    kind: ClassVar[str] = "deep-mrac"
    Config: ClassVar[type[BaseModel]] = DeepMRACConfig

    PB: Array
    A: Array
    B_m: Array
    B_pinv: Array
    gamma: Array
    input_scale: Array
    learning_rate: Array
    weight_decay: Array
    dt: float = eqx.field(static=True)
    hidden: tuple[int, ...] = eqx.field(static=True)
    theta_max: Array  # a leaf, not static: a tuning trial changes it without a recompile
    epsilon: float = eqx.field(static=True)
    targets: str = eqx.field(static=True)
    buffer_size: int = eqx.field(static=True)
    record_every: int = eqx.field(static=True)
    min_change: float = eqx.field(static=True)
    update_every: int = eqx.field(static=True)
    sgd_steps: int = eqx.field(static=True)
    batch_size: int = eqx.field(static=True)
    min_points: int = eqx.field(static=True)
    optimizer: str = eqx.field(static=True)
    clip_norm: float = eqx.field(static=True)
    n_p: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    n_phi: int = eqx.field(static=True)

    #: the model error over the last step, from two measured states (the cl-mrac helper)
    model_error = ConcurrentLearningMRAC.model_error

    def __init__(self, design: ClosedLoopDesign | None = None, *, dt: float = 0.01, **values: Any) -> None:
        design = require_design(design, "DeepMRAC")
        s = validated(DeepMRACConfig, "DeepMRAC (deep-mrac)", values)
        dt = check_step(dt, "DeepMRAC")
        self.PB = jnp.asarray(design.P @ design.B)
        self.A = jnp.asarray(design.A)
        self.B_m = jnp.asarray(design.B_m)
        self.B_pinv = jnp.asarray(np.linalg.pinv(design.B))
        self.gamma = jnp.asarray(float(s.gamma))
        self.input_scale = jnp.asarray(float(s.input_scale))
        self.learning_rate = jnp.asarray(float(s.learning_rate))
        self.weight_decay = jnp.asarray(float(s.weight_decay))
        self.dt = float(dt)
        self.hidden = tuple(int(h) for h in s.hidden)
        self.theta_max, self.epsilon = jnp.asarray(float(s.theta_max)), float(s.epsilon)
        self.targets = s.targets
        self.buffer_size, self.record_every, self.min_change = s.buffer_size, s.record_every, float(s.min_change)
        self.update_every, self.sgd_steps, self.batch_size = s.update_every, s.sgd_steps, s.batch_size
        self.min_points = min(s.min_points, s.buffer_size)
        self.optimizer, self.clip_norm = s.optimizer, float(s.clip_norm)
        self.n_p, self.m = design.plant.n_p, design.plant.m
        self.n_phi = self.hidden[-1] + 1

    @classmethod
    def from_config(cls, config: DeepMRACConfig, build: BuildContext) -> DeepMRAC:
        return cls(build.design, dt=build.dt, **config.model_dump())

    def check(self, design: ClosedLoopDesign) -> None:
        if (self.n_p, self.m) != (design.plant.n_p, design.plant.m) or not np.allclose(
            np.asarray(self.PB), design.P @ design.B, rtol=1e-12, atol=1e-15
        ):
            raise ConfigError(
                "this deep MRAC was built for another design: build it with DeepMRAC(design) of the same design"
            )

    def sample_time(self) -> float:
        """The step of the model error's finite difference."""
        return self.dt

    def footprint(self, n_steps: int) -> tuple[int, int]:
        """The inner layers' training: ``sgd_steps`` gradient steps at every ``update_every``-th step,
        each over a minibatch (or the whole buffer) through the layers, forwards and backwards.  A
        gradient step over 4 points costs about one loop step (4 solver stages of every component),
        so it counts as ``batch / 4`` loop iterations."""
        if self.sgd_steps == 0:
            return 0, 0
        updates = n_steps // self.update_every
        batch = self.batch_size or self.buffer_size
        width = self.n_p + self.m + 4 * sum(self.hidden)  # inputs, targets, activations and their gradients
        return 8 * batch * width, updates * self.sgd_steps * max(1, batch // 4)

    def signal_roles(self) -> dict[str, Role]:
        """``u_dmrac`` (CONTROL), ``f_hat_dmrac`` (ESTIMATE) and ``dmrac_loss`` (INTERNAL: the buffer
        loss at the last inner-layer update, before its last step)."""
        return {"u_dmrac": Role.CONTROL, "f_hat_dmrac": Role.ESTIMATE, "dmrac_loss": Role.INTERNAL}

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        return (1,) if name == "dmrac_loss" else (m,)

    # ------------------------------------------------------------------ network
    def _tx(self) -> optax.GradientTransformation:
        opt = optax.adam(self.learning_rate) if self.optimizer == "adam" else optax.sgd(self.learning_rate)
        return optax.chain(optax.clip_by_global_norm(self.clip_norm), opt)

    def init_params(self, key: Array) -> tuple:
        """Glorot-uniform weights and zero biases of the inner layers."""
        sizes = (self.n_p, *self.hidden)
        keys = jax.random.split(key, len(self.hidden))
        return tuple((glorot(k, (sizes[i + 1], sizes[i])), jnp.zeros(sizes[i + 1])) for i, k in enumerate(keys))

    def phi(self, params: tuple, x_p: Array) -> Array:
        """The feature vector phi(x_p; theta) = [h_L; 1]."""
        return features(params, self.input_scale * x_p)

    def buffer_loss(self, params: tuple, W: Array, xs: Array, ys: Array, weights: Array) -> Array:
        """``sum_j w_j |W^T phi(x_j) - y_j|^2 / sum_j w_j + weight_decay |theta|^2`` (w_j: 1 for the
        points in use, 0 for empty slots)."""
        pred = jax.vmap(lambda x: W.T @ self.phi(params, x))(xs)  # (p, m)
        sq = jnp.sum((pred - ys) ** 2, axis=1)
        fit = jnp.sum(weights * sq) / jnp.maximum(jnp.sum(weights), 1.0)
        reg = sum(jnp.sum(A * A) + jnp.sum(b * b) for A, b in params)
        return fit + self.weight_decay * reg

    def train(
        self, params: tuple, opt_state: PyTree, W: Array, xs: Array, ys: Array, count: Array, key: Array
    ) -> tuple[tuple, PyTree, Array]:
        """``sgd_steps`` steps of the inner layers on the buffer with W fixed as the last layer.

        Returns the new parameters, optimiser state and the loss before the last step."""
        tx = self._tx()
        n = jnp.minimum(count, self.buffer_size)
        filled = (jnp.arange(self.buffer_size) < n).astype(xs.dtype)
        W = jax.lax.stop_gradient(W)

        def one(carry: tuple, k: Array) -> tuple:
            p, s, _ = carry
            if self.batch_size > 0:  # a minibatch drawn uniformly, with replacement, from the filled slots
                idx = jax.random.randint(jax.random.fold_in(key, k), (self.batch_size,), 0, jnp.maximum(n, 1))
                weights = jnp.ones(self.batch_size)
                bx, by = xs[idx], ys[idx]
            else:
                weights, bx, by = filled, xs, ys
            loss, grad = jax.value_and_grad(self.buffer_loss)(p, W, bx, by, weights)
            updates, s = tx.update(grad, s, p)
            return (optax.apply_updates(p, updates), s, loss), None

        (params, opt_state, loss), _ = jax.lax.scan(
            one, (params, opt_state, jnp.asarray(0.0)), jnp.arange(self.sgd_steps)
        )
        return params, opt_state, loss

    # --------------------------------------------------------------------- loop
    def init(self, key: Array) -> tuple[Array, tuple]:
        k_net, k_run = jax.random.split(key)
        params = self.init_params(k_net)
        n = self.A.shape[0]
        buffer = (jnp.zeros((self.buffer_size, self.n_p)), jnp.zeros((self.buffer_size, self.m)), jnp.asarray(0))
        net = (params, self._tx().init(params), jnp.zeros(1))
        return jnp.zeros((self.n_phi, self.m)), (jnp.zeros(n), jnp.zeros(self.B_m.shape[1]), buffer, net, k_run)

    def sample(self, cont: Array, disc: tuple, ctx: Context) -> tuple:
        W = cont
        x_prev, r_prev, (xs, ys, count), (params, opt_state, loss), key = disc
        # 1. record the step that just ended
        x_mid, f = self.model_error(x_prev, ctx.x, ctx.u_prev, r_prev)
        xj = x_mid[: self.n_p]
        y = f if self.targets == "model-error" else W.T @ self.phi(params, xj)
        slot = count % self.buffer_size
        last = xs[(count + self.buffer_size - 1) % self.buffer_size]
        new = (count == 0) | (jnp.linalg.norm(xj - last) >= self.min_change * jnp.linalg.norm(xj))
        record = (ctx.step > 0) & (ctx.step % self.record_every == 0) & new
        xs = jnp.where(record, xs.at[slot].set(xj), xs)
        ys = jnp.where(record, ys.at[slot].set(y), ys)
        count = jnp.where(record, count + 1, count)
        # 2. the slow time scale: train the inner layers with the current W as the last layer
        if self.sgd_steps > 0:
            key, sub = jax.random.split(key)
            # the condition depends on the step only, so that it stays a real conditional in a vmapped
            # batch; a buffer with too few points keeps the old weights
            due = (ctx.step > 0) & (ctx.step % self.update_every == 0)

            def update(ops: tuple) -> tuple:
                new = self.train(*ops[:2], W, xs, ys, count, sub)
                new = (*new[:2], jnp.reshape(new[2], (1,)))
                return jax.tree.map(lambda a, b: jnp.where(count >= self.min_points, a, b), new, ops)

            params, opt_state, loss = jax.lax.cond(due, update, lambda ops: ops, (params, opt_state, loss))
        return ctx.x, ctx.r, (xs, ys, count), (params, opt_state, loss), key

    def evaluate(self, cont: Array, disc: tuple, ctx: Context) -> tuple[dict[str, Array], Array]:
        W = cont
        params, _, loss = disc[3]
        phi = self.phi(params, ctx.x_p)
        f_hat = W.T @ phi
        y = self.gamma * jnp.outer(phi, ctx.e @ self.PB)  # Gamma phi e^T P B
        return (
            {"u_dmrac": -f_hat, "f_hat_dmrac": f_hat, "dmrac_loss": loss},
            projection(W, y, self.theta_max, self.epsilon),
        )

    def summary(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "hidden": list(self.hidden),
            "n_phi": self.n_phi,
            "targets": self.targets,
            "parameters": int(sum(math.prod(s) for s in self._param_shapes())),
        }

    def _param_shapes(self) -> list[tuple[int, ...]]:
        sizes = (self.n_p, *self.hidden)
        return [shape for i in range(len(self.hidden)) for shape in ((sizes[i + 1], sizes[i]), (sizes[i + 1],))]
