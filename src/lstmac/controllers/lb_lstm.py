"""Lyapunov-based LSTM adapted online (kind ``lb-lstm``).

Griffis, Patil, Hart and Dixon, "Lyapunov-Based Long Short-Term Memory (Lb-LSTM) Neural
Network-Based Control", IEEE Control Systems Letters, 2023 (the same group's Lb-DNN and
Lb-ResNet papers, e.g. Patil, Le, Griffis and Dixon, arXiv 2404.07385, use the same law).
Every weight of an LSTM is adapted online, with no offline training, by a law that comes
from a Lyapunov analysis; the Jacobian of the network output with respect to all its
weights plays the role of the regressor of linear-in-parameters MRAC.  (The paper's text
could not be read here: the law below is the form the group's related papers give, the
Lb-ResNet one above and the stacked-LSTM extension, Shen, Griffis, Wu and Dixon, IEEE TAC
2025; the recurrence, the previous hidden and cell states entering the cell as held inputs,
first-order filtered in continuous time, follows a third-party implementation's reading.)

Network (one LSTM cell of ``hidden_size`` units, gates i, f, g, o as in ``torch.nn.LSTM``,
the existing :class:`~lstmac.controllers.networks.lstm.LSTMNet`, then a linear read-out):

    z      = s * x_p                                    (s: ``input_scale``)
    (h, c) = LSTMCell(z, (h_prev, c_prev); theta)       (h_prev, c_prev: the recurrent state)
    f_hat  = W_o h + b_o,        u_lblstm = -f_hat      (m)

``theta`` is every weight, flattened (``jax.flatten_util.ravel_pytree``): the cell's
``weight_ih``, ``weight_hh`` and bias and the read-out's weight and bias.  With
``e' = A_m e + B (f - f_hat)`` and ``V = e^T P e + theta_tilde^T Gamma^-1 theta_tilde``,
the update that cancels the cross term ``-2 e^T P B Phi' theta_tilde`` is

    theta' = Proj(theta, Gamma Phi'^T B^T P e),     Phi' = d f_hat / d theta    (m x p)

the same sign as the ANN's ``W' = F sb e^T P B`` and MRAC's ``Gamma Phi e^T P B`` (docs/method.md
section 1).  ``Phi'^T (B^T P e)`` is one reverse-mode product (``jax.vjp``) of the
network output, never the full Jacobian.  ``Proj`` is the smooth projection of
:func:`lstmac.controllers.mrac.projection` applied to theta as one column: it keeps
``|theta| <= theta_max``.  Gamma is ``gamma`` on the read-out and ``gamma * gate_gain`` on
the cell weights (``gate_gain = 1``, the default, is the paper's single Gamma; otherwise the
projection is applied to ``Gamma y`` as a whole, which still keeps the bound but is not the
Gamma-weighted operator of the Lyapunov argument).  There is no sigma- or e-modification:
the weights are bounded by the projection alone.

Defaults (``LbLSTMConfig``): 8 hidden units, ``gamma = 50``, ``input_scale = 20``,
``theta_max = 50``, ``epsilon = 0.1``, ``init_scale = 1``, ``gate_gain = 1``, tuned by hand on
the b747 ``paper-train`` schedule (docs/peers.md).

Sampling of the recurrence (the paper's LSTM runs in continuous time, its previous hidden
and cell states entering the cell as inputs held fixed when the Jacobian is taken).  Here:

* the recurrent state is a discrete state, advanced once per step in :meth:`sample`.  During
  step k it holds ``(h_{k-1}, c_{k-1})``, the LSTM state after the samples ``x_p(t_0) ..
  x_p(t_{k-1})``: :meth:`sample` at ``t_k`` applies the cell to the stored sample
  ``x_p(t_{k-1})`` with the current weights and stores ``x_p(t_k)``;
* theta is the continuous state, integrated by the solver (RK4) with the plant.  At every
  solver stage the cell is evaluated on the stage's ``x_p(tau)`` with the held
  ``(h_{k-1}, c_{k-1})`` and the stage's theta, so that at ``tau = t_k`` ``f_hat`` is the
  LSTM's output after the samples up to ``t_k``, and the Jacobian ``Phi'`` is taken
  through this last cell only (the held state is a constant: no back-propagation through
  time, as in the paper).

Initial weights: the cell's are :class:`LSTMNet`'s (Glorot uniform, forget-gate bias 1)
times ``init_scale``, drawn from the run's key; the read-out starts at zero, so ``f_hat(0) =
0`` as the ANN's ``W(0) = 0`` (its Jacobian then drives the read-out first, the cell weights
as soon as the read-out is non-zero).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import equinox as eqx
import numpy as np
from jax.flatten_util import ravel_pytree
from pydantic import BaseModel, Field

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac._strict import StrictModel
from lstmac.controllers.mrac import projection
from lstmac.controllers.networks.lstm import LSTMNet
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import BuildContext, Component, Context, require_design, validated
from lstmac.core.signals import Role

__all__ = ["LyapunovLSTM", "LbLSTMConfig"]

#: The largest Lb-LSTM: its Jacobian is evaluated at every solver stage.
MAX_HIDDEN = 256


class LbLSTMConfig(StrictModel):
    """Settings of the Lyapunov-based LSTM (``[controller.lb-lstm]``)."""

    hidden_size: int = Field(8, ge=1, le=MAX_HIDDEN, description="LSTM hidden units (default 8)")
    gamma: float = Field(
        50.0,
        gt=0,
        description="adaptation rate Gamma on the read-out weights (times I; "
        "default 50, tuned by hand on b747 paper-train)",
    )
    gate_gain: float = Field(
        1.0,
        ge=0,
        description="the cell weights adapt at gamma * gate_gain (default 1: one "
        "Gamma for every weight; 0 adapts the read-out only)",
    )
    theta_max: float = Field(50.0, gt=0, description="projection bound on |theta| over all the weights (default 50)")
    epsilon: float = Field(0.1, gt=0, le=1, description="projection tolerance (default 0.1)")
    init_scale: float = Field(
        1.0,
        ge=0,
        description="the cell's initial weights are LSTMNet's Glorot-uniform "
        "ones (forget bias 1) times this (default 1)",
    )
    input_scale: float | list[float] = Field(
        20.0,
        description="the cell's input is x_p times this: a scalar or "
        "one factor per plant state (default 20, which brings "
        "the b747's alpha and q in rad to order 1-5)",
    )


def _init_bound(n_in: int, hidden: int, scale: float) -> float:
    """The largest |theta(0)| the initialisation can draw (uniform weights, zero read-out)."""
    lim_ih = math.sqrt(6.0 / (n_in + 4 * hidden))
    lim_hh = math.sqrt(6.0 / (hidden + 4 * hidden))
    sq = 4 * hidden * (n_in * lim_ih**2 + hidden * lim_hh**2) + hidden  # + the forget biases (1 each)
    return scale * math.sqrt(sq)


class LyapunovLSTM(Component):
    """The Lyapunov-based LSTM (see the module docstring).

    Arguments:
        design: the closed-loop design (for P B and the sizes).
        hidden_size: hidden units.
        gamma: adaptation rate of the read-out (scalar, times I).
        gate_gain: the cell weights adapt at ``gamma * gate_gain``.
        theta_max, epsilon: the projection's bound on |theta| and its tolerance.
        init_scale: factor on the cell's Glorot initial weights.
        input_scale: factor(s) on x_p before the cell.
    """

    kind: ClassVar[str] = "lb-lstm"
    Config: ClassVar[type[BaseModel]] = LbLSTMConfig

    PB: Array
    gain: Array  # Gamma's diagonal over the flattened weights (p,)
    input_scale: Array
    template: LSTMNet  # the network's structure (its arrays are replaced by theta)
    theta_max: Array  # a leaf, not static: a tuning trial changes it without a recompile
    epsilon: float = eqx.field(static=True)
    init_scale: float = eqx.field(static=True)
    n_p: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    hidden_size: int = eqx.field(static=True)
    n_theta: int = eqx.field(static=True)

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        hidden_size: int = 8,
        gamma: float = 50.0,
        gate_gain: float = 1.0,
        theta_max: float = 50.0,
        epsilon: float = 0.1,
        init_scale: float = 1.0,
        input_scale: float | list[float] | tuple[float, ...] = 20.0,
    ) -> None:
        design = require_design(design, "LyapunovLSTM")
        c = validated(
            LbLSTMConfig,
            "LyapunovLSTM (lb-lstm)",
            {
                "hidden_size": hidden_size,
                "gamma": gamma,
                "gate_gain": gate_gain,
                "theta_max": theta_max,
                "epsilon": epsilon,
                "init_scale": init_scale,
                "input_scale": list(input_scale) if isinstance(input_scale, (tuple, np.ndarray)) else input_scale,
            },
        )
        hidden_size, gamma, gate_gain, theta_max = c.hidden_size, c.gamma, c.gate_gain, c.theta_max
        epsilon, init_scale, input_scale = c.epsilon, c.init_scale, c.input_scale
        self.n_p, self.m = design.plant.n_p, design.plant.m
        scale = (
            np.broadcast_to(np.asarray(input_scale, dtype=float), (self.n_p,))
            if np.ndim(input_scale) == 0
            else np.asarray(input_scale, dtype=float)
        )
        if scale.shape != (self.n_p,) or not np.all(np.isfinite(scale)):
            raise ConfigError(
                f"lb-lstm input_scale must be a number or {self.n_p} finite numbers (one per plant "
                f"state), got {input_scale!r}"
            )
        bound = _init_bound(self.n_p, int(hidden_size), float(init_scale))
        if bound > theta_max / math.sqrt(1.0 + epsilon):
            raise ConfigError(
                f"lb-lstm theta_max = {theta_max} is too small for the initial weights (|theta(0)| "
                f"can reach {bound:.3g}): raise theta_max above {bound * math.sqrt(1 + epsilon):.3g} "
                "or lower init_scale"
            )
        self.PB = jnp.asarray(design.P @ design.B)
        self.input_scale = jnp.asarray(scale)
        self.hidden_size = int(hidden_size)
        self.theta_max = jnp.asarray(float(theta_max))
        self.epsilon = float(epsilon)
        self.init_scale = float(init_scale)
        self.template = LSTMNet(self.n_p, self.hidden_size, self.m, key=jax.random.PRNGKey(0))
        ones = jax.tree.map(jnp.ones_like, self._params(self.template))
        cell_mask = eqx.tree_at(lambda n: (n.head.weight, n.head.bias), ones, replace_fn=jnp.zeros_like)
        is_cell, _ = ravel_pytree(cell_mask)
        self.n_theta = int(is_cell.shape[0])
        self.gain = float(gamma) * jnp.where(is_cell > 0, float(gate_gain), 1.0)

    @classmethod
    def from_config(cls, config: LbLSTMConfig, build: BuildContext) -> LyapunovLSTM:
        return cls(
            build.design,
            hidden_size=config.hidden_size,
            gamma=config.gamma,
            gate_gain=config.gate_gain,
            theta_max=config.theta_max,
            epsilon=config.epsilon,
            init_scale=config.init_scale,
            input_scale=config.input_scale,
        )

    def check(self, design: ClosedLoopDesign) -> None:
        if (self.n_p, self.m) != (design.plant.n_p, design.plant.m) or not np.allclose(
            np.asarray(self.PB), design.P @ design.B, rtol=1e-12, atol=1e-15
        ):
            raise ConfigError(
                "this lb-lstm was built for another design: build it with LyapunovLSTM(design) of the same design"
            )

    # ------------------------------------------------------------ the network
    @staticmethod
    def _params(net: LSTMNet) -> LSTMNet:
        return eqx.filter(net, eqx.is_inexact_array)

    def unflatten(self, theta: Array) -> LSTMNet:
        """The network whose weights are the flat vector ``theta``."""
        params, static = eqx.partition(self.template, eqx.is_inexact_array)
        _, unravel = ravel_pytree(params)
        return eqx.combine(unravel(theta), static)

    def flatten(self, net: LSTMNet) -> Array:
        """All the weights of ``net`` as one vector (the order of :meth:`unflatten`)."""
        return ravel_pytree(self._params(net))[0]

    def output(self, theta: Array, x_p: Array, state: tuple[Array, Array]) -> tuple[Array, tuple[Array, Array]]:
        """``(f_hat, (h, c))``: one cell step from the held recurrent ``state`` on the input x_p."""
        return self.unflatten(theta).step(self.input_scale * x_p, state)

    def jacobian(self, theta: Array, x_p: Array, state: tuple[Array, Array]) -> Array:
        """``Phi' = d f_hat / d theta`` (m x p) at a held recurrent state (for tests and analysis)."""
        return jax.jacrev(lambda th: self.output(th, x_p, state)[0])(theta)

    # --------------------------------------------------------------- the loop
    def signal_roles(self) -> dict[str, Role]:
        """``u_lblstm`` (CONTROL), ``f_hat_lblstm`` (ESTIMATE), ``theta_norm_lblstm`` = |theta| (INTERNAL)."""
        return {"u_lblstm": Role.CONTROL, "f_hat_lblstm": Role.ESTIMATE, "theta_norm_lblstm": Role.INTERNAL}

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        return (1,) if name == "theta_norm_lblstm" else (m,)

    def init(self, key: Array) -> tuple[Array, tuple[Array, Array, Array]]:
        net = LSTMNet(self.n_p, self.hidden_size, self.m, key=key)
        cell = net.cell
        net = eqx.tree_at(
            lambda n: (n.cell.weight_ih, n.cell.weight_hh, n.cell.bias, n.head.weight, n.head.bias),
            net,
            (
                self.init_scale * cell.weight_ih,
                self.init_scale * cell.weight_hh,
                self.init_scale * cell.bias,
                jnp.zeros_like(net.head.weight),
                jnp.zeros_like(net.head.bias),
            ),
        )
        zeros = jnp.zeros(self.hidden_size)
        return self.flatten(net), (zeros, zeros, jnp.zeros(self.n_p))  # theta; (h, c, last sample of x_p)

    def sample(self, cont: Array, disc: tuple[Array, Array, Array], ctx: Context) -> tuple[Array, Array, Array]:
        h, c, x_last = disc
        _, (h_new, c_new) = self.output(cont, x_last, (h, c))
        first = ctx.step == 0  # nothing sampled before t_0
        return jnp.where(first, h, h_new), jnp.where(first, c, c_new), ctx.x_p

    def evaluate(self, cont: Array, disc: tuple[Array, Array, Array], ctx: Context) -> tuple[dict[str, Array], Array]:
        theta = cont
        h, c, _ = disc
        f_hat, pullback = jax.vjp(lambda th: self.output(th, ctx.x_p, (h, c))[0], theta)
        (jt_v,) = pullback(ctx.e @ self.PB)  # Phi'^T B^T P e  (p,)
        y = (self.gain * jt_v)[:, None]
        dtheta = projection(theta[:, None], y, self.theta_max, self.epsilon)[:, 0]
        norm = jnp.sqrt(jnp.sum(theta * theta, keepdims=True))
        return {"u_lblstm": -f_hat, "f_hat_lblstm": f_hat, "theta_norm_lblstm": norm}, dtheta

    def summary(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "hidden_size": self.hidden_size,
            "n_weights": self.n_theta,
            "gamma": np.unique(np.asarray(self.gain)).tolist(),
            "theta_max": float(self.theta_max),
            "epsilon": self.epsilon,
            "init_scale": self.init_scale,
            "input_scale": np.asarray(self.input_scale).tolist(),
        }
