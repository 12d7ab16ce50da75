"""Adam whose bias corrections are accurate in float32 (otherwise optax's Adam).

``optax.adam`` computes the bias corrections ``1 - β^t`` in the parameters' float type.
In float32, β₂ = 0.999 is stored as 0.99900001, so ``1 - β₂^t`` is too small for the
first hundreds of steps and every Adam step slightly too large: the largest rounding
error of a float32 update, and what kept a float32 run from tracking PyTorch's Adam
(which computes the corrections in double; measured in ``experiments/parity/README.md``).
Here ``1 - β^t = -expm1(t · log β)``, with ``log β`` taken in double.

The state is optax's (``(ScaleByAdamState(count, mu, nu), EmptyState())``), so
checkpoints and the torch converter treat both alike.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import optax


def _bias_correction(moment, decay: float, count: jax.Array):
    """``moment / (1 - decay^count)``, the denominator computed without cancellation."""
    log_decay = math.log(decay)

    def correct(t):
        correction = -jnp.expm1(count.astype(t.dtype) * jnp.asarray(log_decay, t.dtype))
        return t / correction

    return jax.tree.map(correct, moment)


def scale_by_adam(b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8) -> optax.GradientTransformation:
    """``optax.scale_by_adam`` (same moments, same state) with accurate bias corrections."""

    def init_fn(params):
        # Two separate trees: a donated state must not hold one buffer twice.
        mu = jax.tree.map(jnp.zeros_like, params)
        nu = jax.tree.map(jnp.zeros_like, params)
        return optax.ScaleByAdamState(count=jnp.zeros([], jnp.int32), mu=mu, nu=nu)

    def update_fn(updates, state, params=None):
        del params
        mu = optax.tree.update_moment(updates, state.mu, b1, 1)
        nu = optax.tree.update_moment_per_elem_norm(updates, state.nu, b2, 2)
        count = optax.safe_increment(state.count)
        mu_hat = _bias_correction(mu, b1, count)
        nu_hat = _bias_correction(nu, b2, count)
        updates = jax.tree.map(lambda m, v: m / (jnp.sqrt(v) + eps), mu_hat, nu_hat)
        return updates, optax.ScaleByAdamState(count=count, mu=mu, nu=nu)

    return optax.GradientTransformation(init_fn, update_fn)


def adam(learning_rate: float, b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8) -> optax.GradientTransformation:
    """Adam (Kingma & Ba, 2015) as ``optax.adam(learning_rate)``, with accurate bias
    corrections in float32 (see the module docstring)."""
    return optax.chain(scale_by_adam(b1, b2, eps), optax.scale_by_learning_rate(learning_rate))


def optimizer(learning_rate, weight_decay: float = 0.0, clip_norm: float = 0.0) -> optax.GradientTransformation:
    """The networks' optimizer: ``adam(learning_rate)``, optionally with decoupled weight
    decay (``optax.adamw``'s chain: Adam's step plus ``weight_decay · params``, both scaled
    by the learning rate) and with the gradient clipped to ``clip_norm`` by its global norm
    first (``optax.clip_by_global_norm``).

    With both switches at 0 this is ``adam(learning_rate)`` itself: the same ops and state.
    """
    if not weight_decay and not clip_norm:
        return adam(learning_rate)
    parts = [optax.clip_by_global_norm(clip_norm)] if clip_norm else []
    parts.append(scale_by_adam())
    if weight_decay:
        parts.append(optax.add_decayed_weights(weight_decay))
    parts.append(optax.scale_by_learning_rate(learning_rate))
    return optax.chain(*parts)
