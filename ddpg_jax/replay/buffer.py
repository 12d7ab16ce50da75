"""``make_buffer(config)``: the replay buffer a config asks for, behind one interface."""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from ddpg_jax.replay.base import Buffer
from ddpg_jax.replay.levels import with_level_obs
from ddpg_jax.replay.prioritized import make_prioritized_buffer
from ddpg_jax.replay.uniform import make_uniform_buffer

if TYPE_CHECKING:  # config is on the same floor; only its fields are read here
    from ddpg_jax.config import Config


def make_buffer(config: Config, dtype=jnp.float32, demo_size: int = 0) -> Buffer:
    """A uniform or prioritized buffer (``config.buffer``) of ``config.buffer_size``
    one-step transitions that samples ``config.n_step``-step transitions with
    ``config.gamma``; PER settings from ``config.per_*``. ``dtype`` is the float dtype of
    the run (the prioritized buffer keeps its priorities in it). ``demo_size`` slots at the
    front are kept for demonstrations (``Buffer.load_demos``; 0: none). A pixel run's
    buffer (``config.pixels``) stores its observations as 8-bit levels (``replay.levels``).

    Raises:
      ValueError: on an unknown ``config.buffer`` or invalid replay settings.
    """
    buffer = _make_buffer(config, dtype, demo_size)
    return with_level_obs(buffer, dtype) if config.pixels else buffer


def _make_buffer(config: Config, dtype, demo_size: int) -> Buffer:
    if config.buffer == "uniform":
        return make_uniform_buffer(config.buffer_size, config.n_step, config.gamma, demo_size)
    if config.buffer == "prioritized":
        return make_prioritized_buffer(
            config.buffer_size,
            n_step=config.n_step,
            gamma=config.gamma,
            alpha=config.per_alpha,
            beta0=config.per_beta0,
            beta_steps=config.per_beta_steps,
            dtype=dtype,
            demo_size=demo_size,
        )
    raise ValueError(f"buffer={config.buffer!r} is invalid; allowed: 'uniform' or 'prioritized'")
