"""A buffer that keeps a pixel run's observations as 8-bit gray levels.

Every value of a pixel observation is ``float32(l) / 255`` for a level ``l`` in 0..255
(``pixel_format``: the host path divides the frame's uint8 levels, the JAX renderer takes
them from the same table), so the buffer can store ``l`` itself, a quarter of a float32
and an eighth of a float64, and give the same floats back bit for bit at sample time.
A buffer of the same memory then holds four times the steps. ``with_level_obs`` wraps
any ``Buffer`` (uniform or prioritized, with n-step returns and demonstrations): its
items' ``obs`` and ``next_obs`` are stored as uint8 and its batches' are decoded.
"""

from __future__ import annotations

import jax.numpy as jnp

from ddpg_jax.pixel_format import LEVELS, level_values
from ddpg_jax.replay.base import Buffer, BufferSample, Transition


def level_table(dtype) -> jnp.ndarray:
    """``[LEVELS + 1]``: the observation value of each level, ``float32(l) / LEVELS`` in
    ``dtype`` (what the environments make, then the run's dtype)."""
    return jnp.asarray(level_values(), dtype)


def to_levels(x: jnp.ndarray) -> jnp.ndarray:
    """The level of each value ``float32(l) / LEVELS`` (exact for those; others round)."""
    return jnp.clip(jnp.round(jnp.asarray(x, jnp.float32) * LEVELS), 0, LEVELS).astype(jnp.uint8)


def with_level_obs(buffer: Buffer, dtype) -> Buffer:
    """``buffer`` storing ``obs`` and ``next_obs`` as levels (uint8), returning them in
    ``dtype``, the run's float dtype; its other fields and functions are unchanged."""
    table = level_table(dtype)

    def encode(item: Transition) -> Transition:
        return item._replace(obs=to_levels(item.obs), next_obs=to_levels(item.next_obs))

    def init(example: Transition):
        return buffer.init(encode(example))

    def add(state, item: Transition, hyper=None):
        return buffer.add(state, encode(item), hyper)

    def sample(key, state, batch_size: int, step=0, hyper=None) -> BufferSample:
        drawn = buffer.sample(key, state, batch_size, step, hyper)
        batch = drawn.experience
        return drawn._replace(experience=batch._replace(obs=table[batch.obs], next_obs=table[batch.next_obs]))

    def load_demos(state, items: Transition, hyper=None):
        return buffer.load_demos(state, encode(items), hyper)

    return buffer._replace(init=init, add=add, sample=sample,
                           load_demos=load_demos if buffer.load_demos is not None else None)
