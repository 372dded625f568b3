"""Robustifying term v (paper eq 20, docs/method.md section 1).

    v = -(B^T P e / |B^T P e|) k_z |e| (|Z_hat|_F + Z_M),    v = 0 where B^T P e = 0,
    Z_hat = blockdiag(W_hat, V_hat),  Z_M = sqrt(W_M^2 + V_M^2).

Theorem 1 needs ``k_z > C_2 = 2 C_sigma' Z_M``; the paper's simulations use k_z = 0.
"""

from __future__ import annotations

import math

import equinox as eqx

from lstmac._jax import Array, jnp

__all__ = ["RobustifyingTerm"]


class RobustifyingTerm(eqx.Module):
    """The robustifying term of eq 20.

    Arguments:
        PB: the product P B (n, m).
        k_z: gain (>= 0).
        W_M, V_M: the known bounds on the ideal weights (Assumption 2).
    """

    PB: Array
    k_z: Array
    Z_M: Array
    active: bool = eqx.field(static=True)

    def __init__(self, PB: Array, k_z: float = 0.0, W_M: float = 5.0, V_M: float = 25.0) -> None:
        self.PB = jnp.asarray(PB)
        self.k_z = jnp.asarray(float(k_z))
        self.Z_M = jnp.asarray(math.sqrt(W_M**2 + V_M**2))
        self.active = float(k_z) != 0.0  # k_z = 0 gives v = 0 exactly; skip the work

    def __call__(self, e: Array, W: Array, V: Array) -> Array:
        if not self.active:
            return jnp.zeros(self.PB.shape[1])
        bpe = self.PB.T @ e  # B^T P e, (m,)
        sq = jnp.sum(bpe**2)
        nonzero = sq > 0
        norm_bpe = jnp.sqrt(jnp.where(nonzero, sq, 1.0))  # double-where keeps gradients finite
        norm_e = jnp.sqrt(jnp.sum(e**2))
        z_hat = jnp.sqrt(jnp.sum(W**2) + jnp.sum(V**2))  # |blockdiag(W, V)|_F
        v = -(bpe / norm_bpe) * self.k_z * norm_e * (z_hat + self.Z_M)
        return jnp.where(nonzero, v, jnp.zeros_like(v))
