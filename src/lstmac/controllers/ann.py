"""Adaptive two-layer neural network (paper eqs 14-17, docs/method.md section 1).

With the bias terms kept explicit:

    xb = [x_p; 1]                       (n_p+1)
    z  = V^T xb                         V: (n_p+1) x n_h
    sb = [sigma(z); 1]                  (n_h+1)
    f_hat = W^T sb,   u_ad = -f_hat     W: (n_h+1) x m
    S' = d sb / d z                     (n_h+1) x n_h, last row zero
    W' = F (sb - S' V^T xb) e^T P B - F kappa |e| W
    V' = G xb e^T P B W^T S'          - G kappa |e| V

The paper's values (the defaults): n_h = 4, sigmoid, F = G = 10 I, W(0) = 0,
V(0) ~ U(0, 1) (biases included), kappa = 0, k_z = 0.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import equinox as eqx
import numpy as np
from numpy.typing import ArrayLike
from pydantic import BaseModel, Field, field_validator, model_validator

from lstmac._errors import ConfigError
from lstmac._jax import Array, jax, jnp
from lstmac._strict import StrictModel
from lstmac.controllers.robust import RobustifyingTerm
from lstmac.core.baseline import ClosedLoopDesign
from lstmac.core.component import BuildContext, Component, Context, require_design, validated
from lstmac.core.signals import Role

__all__ = ["AdaptiveNN", "ANNConfig", "ACTIVATIONS"]

Gain = float | list[float] | list[list[float]]
#: The largest ANN: beyond this a rollout takes minutes per simulated minute on a CPU.
MAX_HIDDEN = 4096
#: The largest weight bound W_M, V_M: their squares and Theorem 1's products stay finite.
MAX_BOUND = 1e100


class ANNConfig(StrictModel):
    """Settings of the adaptive NN (``[controller.ann]``); every default is the paper's (docs/method.md section 2)."""

    n_hidden: int = Field(
        4, ge=1, le=MAX_HIDDEN, description=f"hidden neurons n_h (default 4, paper; at most {MAX_HIDDEN})"
    )
    activation: Literal["sigmoid", "tanh"] = Field(
        "sigmoid", description="sigmoid (default; matches the paper's figures) or tanh"
    )
    F: Gain = Field(10.0, description="learning rate F: a scalar (times I) or an SPD matrix (default 10 I, paper)")
    G: Gain = Field(10.0, description="learning rate G (default 10 I, paper)")
    kappa: float = Field(0.0, ge=0, description="e-modification gain kappa (default 0, paper)")
    k_z: float = Field(0.0, ge=0, description="robustifying gain k_z (default 0, paper)")
    W_M: float = Field(
        5.0,
        ge=0,
        description="bound on the ideal outer weights |W|_F (robustifying term, Theorem 1); "
        "default 5, the b747 value of docs/stability.md",
    )
    V_M: float = Field(25.0, ge=0, description="bound on the ideal inner weights |V|_F; default 25 (b747)")
    V0_low: float = Field(0.0, description="V(0) ~ U(V0_low, V0_high) (default U(0, 1), paper)")
    V0_high: float = Field(1.0, description="see V0_low")

    @field_validator("W_M", "V_M")
    @classmethod
    def _bounded(cls, v: float) -> float:
        if v > MAX_BOUND:
            raise ValueError(
                f"must be at most {MAX_BOUND:g} (a bound on the ideal weights, whose square must stay "
                f"finite), got {v:g}"
            )
        return v

    @model_validator(mode="after")
    def _range(self) -> ANNConfig:
        if self.V0_high < self.V0_low:
            raise ValueError("V0_high must be >= V0_low")
        return self


def _sigmoid(z: Array) -> tuple[Array, Array]:
    s = jax.nn.sigmoid(z)
    return s, s * (1.0 - s)


def _tanh(z: Array) -> tuple[Array, Array]:
    s = jnp.tanh(z)
    return s, 1.0 - s * s


ACTIVATIONS = {"sigmoid": _sigmoid, "tanh": _tanh}
# Known bounds |sigma| <= C_sigma, |sigma'| <= C_sigma' used by the stability tools.
ACTIVATION_BOUNDS = {"sigmoid": (1.0, 0.25), "tanh": (1.0, 1.0)}


def _gain(name: str, value: Any, size: int) -> Array:
    """A learning rate as given: a positive scalar (times I) or an SPD matrix."""
    bad = isinstance(value, (bool, str, bytes, dict)) or (
        isinstance(value, (list, tuple))
        and any(isinstance(v, (bool, str, bytes, dict)) for v in np.ravel(np.asarray(value, dtype=object)))
    )
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        bad = True
    if bad:
        raise ConfigError(f"ANN learning rate {name} must be a positive number or an SPD matrix, got {value!r:.60}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"ANN learning rate {name} must be finite, got {value!r:.60}")
    if arr.ndim == 0:
        if not arr > 0:
            raise ConfigError(f"ANN learning rate {name} must be positive, got {float(arr)}")
        return jnp.asarray(arr)
    if arr.shape != (size, size):
        raise ConfigError(f"ANN learning rate {name} must be a scalar or a {size}x{size} matrix, got shape {arr.shape}")
    if not np.allclose(arr, arr.T) or np.linalg.eigvalsh(arr).min() <= 0:
        raise ConfigError(f"ANN learning rate {name} must be symmetric positive definite")
    return jnp.asarray(arr)


class AdaptiveNN(Component):
    """The ANN controller with Lyapunov-based update laws and an optional robustifying term (kind ``ann``).

    Signals: ``u_ad = -f_hat`` and ``v`` (CONTROL), its estimate ``f_hat_ann`` (ESTIMATE), and
    with ``record_weights`` the weights ``ann_W``, ``ann_V`` (INTERNAL).

    Arguments:
        design: the closed-loop design (for P B and the sizes).
        n_hidden: hidden neurons n_h (default 4).
        activation: ``"sigmoid"`` (default, matches the paper's figures) or ``"tanh"``.
        F, G: learning rates, scalars (meaning that times I) or SPD matrices of size n_h+1 and
            n_p+1 (default 10).
        kappa: e-modification gain (default 0).
        k_z: robustifying gain (default 0: no robustifying term).
        W_M, V_M: bounds on the ideal weights used by the robustifying term (defaults 5 and 25,
            the b747 values of docs/stability.md).
        V0_range: V(0) is drawn from U(low, high) (default (0, 1)).
        record_weights: also record W and V at every step (for the Lyapunov monitor).
    """

    kind: ClassVar[str] = "ann"
    Config: ClassVar[type[BaseModel]] = ANNConfig

    PB: Array
    F: Array
    G: Array
    kappa: Array
    robust: RobustifyingTerm
    use_emod: bool = eqx.field(static=True)
    n_p: int = eqx.field(static=True)
    m: int = eqx.field(static=True)
    n_hidden: int = eqx.field(static=True)
    activation: str = eqx.field(static=True)
    V0_range: tuple[float, float] = eqx.field(static=True)
    record_weights: bool = eqx.field(static=True)

    def __init__(
        self,
        design: ClosedLoopDesign | None = None,
        *,
        n_hidden: int = 4,
        activation: str = "sigmoid",
        F: ArrayLike = 10.0,
        G: ArrayLike = 10.0,
        kappa: float = 0.0,
        k_z: float = 0.0,
        W_M: float = 5.0,
        V_M: float = 25.0,
        V0_range: tuple[float, float] = (0.0, 1.0),
        record_weights: bool = False,
    ) -> None:
        require_design(design, "AdaptiveNN")
        if not isinstance(V0_range, (tuple, list, np.ndarray)) or len(V0_range) != 2:
            raise ConfigError(f"AdaptiveNN V0_range must be two numbers (low, high), got {V0_range!r:.60}")
        c = validated(
            ANNConfig,
            "AdaptiveNN (ann)",
            {
                "n_hidden": n_hidden,
                "activation": activation,
                "kappa": kappa,
                "k_z": k_z,
                "W_M": W_M,
                "V_M": V_M,
                "V0_low": V0_range[0],
                "V0_high": V0_range[1],
            },
        )
        n_hidden, activation, kappa, k_z, W_M, V_M = c.n_hidden, c.activation, c.kappa, c.k_z, c.W_M, c.V_M
        V0_range = (c.V0_low, c.V0_high)
        self.n_p = design.plant.n_p
        self.m = design.plant.m
        self.n_hidden = int(n_hidden)
        self.activation = activation
        self.PB = jnp.asarray(design.P @ design.B)
        self.F = _gain("F", F, self.n_hidden + 1)
        self.G = _gain("G", G, self.n_p + 1)
        self.kappa = jnp.asarray(float(kappa))
        self.use_emod = float(kappa) != 0.0  # kappa = 0 drops the e-modification terms exactly
        self.robust = RobustifyingTerm(self.PB, k_z, W_M, V_M)
        self.V0_range = (float(V0_range[0]), float(V0_range[1]))
        self.record_weights = bool(record_weights)

    @classmethod
    def from_config(cls, config: ANNConfig, build: BuildContext, *, record_weights: bool = False) -> AdaptiveNN:
        """The ANN of a validated config (the one factory used by the config, training and the studies)."""
        return cls(
            build.design,
            n_hidden=config.n_hidden,
            activation=config.activation,
            F=np.asarray(config.F, dtype=float),
            G=np.asarray(config.G, dtype=float),
            kappa=config.kappa,
            k_z=config.k_z,
            W_M=config.W_M,
            V_M=config.V_M,
            V0_range=(config.V0_low, config.V0_high),
            record_weights=record_weights,
        )

    def check(self, design: ClosedLoopDesign) -> None:
        if (self.n_p, self.m) != (design.plant.n_p, design.plant.m):
            raise ConfigError(
                f"this AdaptiveNN was built for a plant with {self.n_p} states and {self.m} input(s); "
                f"the simulator's plant has {design.plant.n_p} and {design.plant.m}"
            )
        PB = design.P @ design.B
        if not np.allclose(np.asarray(self.PB), PB, rtol=1e-12, atol=1e-15):
            raise ConfigError(
                "this AdaptiveNN was built for another design (its P B differs from the simulator's): "
                "build it with AdaptiveNN(design) of the same design"
            )

    def signal_roles(self) -> dict[str, Role]:
        """``u_ad`` and ``v`` (CONTROL), ``f_hat_ann`` (ESTIMATE); with ``record_weights`` the weights
        (INTERNAL, flattened row-major)."""
        roles = {"u_ad": Role.CONTROL, "v": Role.CONTROL, "f_hat_ann": Role.ESTIMATE}
        if self.record_weights:
            roles.update({"ann_W": Role.INTERNAL, "ann_V": Role.INTERNAL})
        return roles

    def signal_shape(self, name: str, m: int) -> tuple[int, ...]:
        return {"ann_W": ((self.n_hidden + 1) * self.m,), "ann_V": ((self.n_p + 1) * self.n_hidden,)}.get(name, (m,))

    def init(self, key: Array) -> tuple[tuple[Array, Array], None]:
        W0 = jnp.zeros((self.n_hidden + 1, self.m))
        lo, hi = self.V0_range
        V0 = jax.random.uniform(key, (self.n_p + 1, self.n_hidden), minval=lo, maxval=hi, dtype=jnp.float64)
        return (W0, V0), None

    def estimate(self, W: Array, V: Array, x_p: Array) -> Array:
        """f_hat = W^T [sigma(V^T [x_p; 1]); 1]."""
        xb = jnp.append(x_p, 1.0)
        sig, _ = ACTIVATIONS[self.activation](V.T @ xb)
        return W.T @ jnp.append(sig, 1.0)

    def evaluate(
        self, cont: tuple[Array, Array], disc: None, ctx: Context
    ) -> tuple[dict[str, Array], tuple[Array, Array]]:
        W, V = cont
        e = ctx.e
        xb = jnp.append(ctx.x_p, 1.0)  # [x_p; 1]
        z = V.T @ xb  # V^T xb
        sig, dsig = ACTIVATIONS[self.activation](z)
        sb = jnp.append(sig, 1.0)  # [sigma(z); 1]
        f_hat = W.T @ sb
        ePB = e @ self.PB  # e^T P B, (m,)
        Sp_z = jnp.append(dsig * z, 0.0)  # S' V^T xb  (S' = [diag(sigma'); 0])
        WtSp = W[:-1, :].T * dsig  # W^T S', (m, n_h)
        dW = jnp.outer(sb - Sp_z, ePB)
        ePB_WtSp = ePB[0] * WtSp[0]  # e^T P B W^T S' (n_h,), summed over inputs
        for j in range(1, self.m):
            ePB_WtSp = ePB_WtSp + ePB[j] * WtSp[j]
        dV = jnp.outer(xb, ePB_WtSp)
        if self.use_emod:
            norm_e = jnp.sqrt(jnp.sum(e * e))
            dW = dW - self.kappa * norm_e * W
            dV = dV - self.kappa * norm_e * V
        dW = self.F * dW if self.F.ndim == 0 else self.F @ dW
        dV = self.G * dV if self.G.ndim == 0 else self.G @ dV
        v = self.robust(e, W, V)
        out = {"u_ad": -f_hat, "v": v, "f_hat_ann": f_hat}
        if self.record_weights:
            out["ann_W"] = W.reshape(-1)
            out["ann_V"] = V.reshape(-1)
        return out, (dW, dV)

    def summary(self) -> dict[str, Any]:
        return {
            "kind": "ann",
            "n_hidden": self.n_hidden,
            "activation": self.activation,
            "F": np.asarray(self.F).tolist(),  # scalar means F * I
            "G": np.asarray(self.G).tolist(),
            "kappa": float(self.kappa),
            "k_z": float(self.robust.k_z),
            "Z_M": float(self.robust.Z_M),
            "V0_range": list(self.V0_range),
        }
