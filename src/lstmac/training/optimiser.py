"""The training optimiser (paper Section III-A, MATLAB's trainingOptions as docs/method.md section 2 reads
them): coupled L2, per-parameter (or global) gradient clipping, Adam, a constant or cosine rate."""

from __future__ import annotations

from typing import Any

import optax

from lstmac._jax import Array, jax, jnp
from lstmac.config.training import TrainHyperparams
from lstmac.controllers.networks import RecurrentNetwork

__all__ = ["make_optimizer"]


def _clip_per_parameter(max_norm: float) -> optax.GradientTransformation:
    """Scale each parameter's gradient to L2 norm <= max_norm (MATLAB's 'l2norm' method)."""

    def fn(updates: Any, params: Any = None) -> Any:
        def clip(g: Array) -> Array:
            norm = jnp.sqrt(jnp.sum(g * g))
            return g * jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-300))

        return jax.tree.map(clip, updates)

    return optax.stateless(fn)


def make_optimizer(s: TrainHyperparams, params: RecurrentNetwork) -> optax.GradientTransformation:
    """Coupled L2 on the weight matrices (added to the gradient, as MATLAB's L2Regularization),
    then clipping, then Adam, then the learning rate."""
    parts = [optax.add_decayed_weights(s.l2, mask=params.weight_mask())]
    if s.clip_mode == "per-parameter":
        parts.append(_clip_per_parameter(s.clip))
    elif s.clip_mode == "global":
        parts.append(optax.clip_by_global_norm(s.clip))
    parts.append(optax.scale_by_adam(b1=s.beta1, b2=s.beta2, eps=1e-8))
    if s.lr_schedule == "cosine":  # one Adam step per grad step of every episode
        decay = optax.cosine_decay_schedule(s.lr, s.episodes * s.grad_steps, alpha=s.lr_final)
        parts.append(optax.scale_by_schedule(lambda count: -decay(count)))
    else:
        parts.append(optax.scale(-s.lr))
    return optax.chain(*parts)
