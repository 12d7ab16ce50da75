"""DrQ's random shift of pixel observations (Yarats, Kostrikov and Fergus, 2021, "Image
Augmentation Is All You Need"): each image padded by ``pad`` pixels with its edges
replicated, then cropped back to its size at an offset drawn per sample, the same offset
for all of a sample's stacked frames. Imports nothing of the package but the pixel format.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddpg_jax.pixel_format import FRAMES, SIZE


def random_shift(key: jax.Array, obs: jax.Array, pad: int, size: int = SIZE,
                 frames: int = FRAMES) -> jax.Array:
    """Shifts each flat pixel observation by up to ``pad`` pixels in each direction.

    Args:
      key: a PRNG key (one offset per sample is drawn from it).
      obs: ``[B, size * size * frames]``, each a ``[size, size, frames]`` image, row-major.
      pad: the largest shift (DrQ's 4); 0 returns ``obs``.

    Returns:
      ``[B, size * size * frames]``: each image padded by ``pad`` (edge-replicated) and
      cropped back to ``size`` x ``size`` at an offset ``(dy, dx)`` in ``[0, 2 pad]²``.
    """
    if pad == 0:
        return obs
    batch = obs.shape[0]
    images = obs.reshape(batch, size, size, frames)
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (batch, 2), 0, 2 * pad + 1)

    def crop(image, offset):
        return jax.lax.dynamic_slice(image, (offset[0], offset[1], 0), (size, size, frames))

    return jax.vmap(crop)(padded, offsets).reshape(batch, -1)
