"""JAX set-up shared by every module: float64 everywhere."""

from __future__ import annotations

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

Array = jax.Array
FLOAT = jnp.float64

__all__ = ["Array", "FLOAT", "jax", "jnp"]
