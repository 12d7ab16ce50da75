"""The linear decay shared by the learning rates (per update) and the exploration noise
(per environment step)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def linear_decay(count: jax.Array, steps: int, final_fraction: float, dtype) -> jax.Array:
    """The factor ``final + (1 - final) · clip(1 - count / steps, 0, 1)``: 1 at count 0,
    down linearly to ``final_fraction`` at ``steps``, constant after (optax's
    ``linear_schedule``, written with the operations in this order so that the compiled
    update keeps its rounding).

    Args:
      count: integer ``[]`` (or any shape), the updates or environment steps done.
      steps: the length of the decay, > 0.
      final_fraction: the factor from ``steps`` on, in [0, 1].
      dtype: the float type of the factor and of the count's division.
    """
    left = jnp.clip(1.0 - count.astype(dtype) / steps, 0.0, 1.0)
    return final_fraction + (1.0 - final_fraction) * left
