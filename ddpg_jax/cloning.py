"""Behaviour cloning on demonstrations, the actor's extra loss term of DDPGfD-style
training (Vecerik et al. 2017, arXiv:1707.08817; Nair et al. 2018, arXiv:1709.10089).

With ``bc_weight`` W > 0 the actor minimises ``-mean Q(s, μ(s)) + W_t · bc_loss``, where
``bc_loss`` is the mean over the batch's demonstration items only of ``||μ(s) - a||²``
and ``W_t`` decays linearly from W to 0 over ``bc_steps`` updates (0: constant). The
agent's own items are left out: their actions are its noisy exploration, which cloning
would pull the actor back to.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.schedules import linear_decay


class BehaviourCloning(NamedTuple):
    """The term's inputs: the batch's actions ``[B, act_dim]``, its demo mask ``[B]`` (1.0
    on demonstration items) and the term's weight ``[]`` (decayed)."""

    demo_action: jax.Array
    mask: jax.Array
    weight: jax.Array


def cloning_inputs(action: jax.Array, demo_mask: jax.Array | None, step: jax.Array,
                   bc_weight: float, bc_steps: int, dtype: Any) -> BehaviourCloning | None:
    """The term's inputs for one update, None with ``bc_weight`` 0 (the plain update).

    Args:
      action: ``[B, act_dim]``, the batch's stored actions.
      demo_mask: ``[B]`` bool, the demonstration items (None: none).
      step: ``[]`` int, the updates done before this one (the decay's count).
      bc_weight: W (static).
      bc_steps: the decay's length in updates (static; 0: no decay).
      dtype: the float dtype of the run.
    """
    if not bc_weight:
        return None
    mask = jnp.zeros(action.shape[:1], dtype) if demo_mask is None else demo_mask.astype(dtype)
    weight = jnp.asarray(bc_weight, dtype)
    if bc_steps:
        weight = weight * linear_decay(step, bc_steps, 0.0, dtype)
    return BehaviourCloning(action, mask, weight)


def bc_loss(action: jax.Array, bc: BehaviourCloning) -> jax.Array:
    """``Σ_b m_b ||μ(s_b) - a_b||² / max(Σ_b m_b, 1)``: the mean over the demo items (a
    batch without any gives 0).

    Args:
      action: ``[B, act_dim]``, the actor's actions on the batch.
      bc: the demo actions, mask and weight.
    """
    squared = jnp.sum(jnp.square(action - bc.demo_action), axis=-1)
    return jnp.sum(bc.mask * squared) / jnp.maximum(jnp.sum(bc.mask), 1.0)
