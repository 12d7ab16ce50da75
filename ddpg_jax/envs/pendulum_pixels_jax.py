"""``Pendulum-v1`` seen through its frames, in JAX: the on-device twin of the host loop's
``ddpg_jax/Pendulum-pixels-v1`` (``envs.pixels.PixelFrames`` over Gymnasium's
``render()``).

The dynamics, reward and time limit are ``pendulum_jax``'s; each step draws the new frame
with ``pendulum_render_jax`` (the rod at the new θ and the torque arrow of the clipped
action, Gymnasium's ``last_u``) and pushes it onto the frame stack; a reset draws its
frame without the arrow (Gymnasium's ``last_u`` is None then) and fills the stack with
it. The observation is ``pixel_format``'s, as the host path makes it: the last ``FRAMES``
grayscale ``SIZE`` x ``SIZE`` frames stacked on the last axis, flattened, in [0, 1] (each
level ``l`` as ``float32(l) / 255``, from ``pixel_format.level_values`` so that it is the
host's division bit for bit). Evaluation metrics that read the observation do not apply,
so it has none, as the host's pixel id.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.envs.jax_env import JaxEnv, JaxEnvSpec
from ddpg_jax.envs.pendulum_jax import MAX_TORQUE, PendulumState, eval_starts, make_pendulum
from ddpg_jax.envs.pendulum_render_jax import make_renderer
from ddpg_jax.pixel_format import FRAMES, SIZE, level_values, pixels_id

ENV_ID = pixels_id("Pendulum-v1")


class PixelState(NamedTuple):
    """The pendulum's state and its frame stack (a pytree; batch it by ``vmap``).

    Attributes:
      pendulum: a ``PendulumState``.
      frames: ``[SIZE, SIZE, FRAMES]`` uint8, the oldest frame first.
    """

    pendulum: PendulumState
    frames: jax.Array


def make_pendulum_pixels_env(dtype: Any = jnp.float32) -> JaxEnv:
    """``ddpg_jax/Pendulum-pixels-v1`` behind the loops' interface (``jax_env.JaxEnv``).

    Args:
      dtype: float dtype of the pendulum's state, the observation and the reward.

    Returns:
      A ``JaxEnv`` whose observation is ``[SIZE * SIZE * FRAMES]`` in ``dtype``.
    """
    pendulum = make_pendulum(dtype=dtype)
    frame = make_renderer(SIZE).frame
    levels = jnp.asarray(level_values(), dtype)

    def observe(frames):
        return levels[frames].reshape(-1)

    def start(pstate):
        drawn = frame(pstate.theta, jnp.zeros((), jnp.float32), jnp.zeros((), bool))
        frames = jnp.repeat(drawn[..., None], FRAMES, axis=-1)
        return PixelState(pstate, frames), observe(frames)

    def reset(key):
        """A start state of ``Pendulum-v1`` and its stack of one repeated frame."""
        return start(pendulum.reset(key)[0])

    def reset_to_start(values):
        """The state ``(θ, θ̇)`` of an entry of ``eval_starts`` and its frame stack."""
        return start(pendulum.reset_to(values[0], values[1])[0])

    def step(state, action):
        """``pendulum_jax``'s step, then the new frame pushed onto the stack.

        Args:
          state: a ``PixelState``.
          action: ``[1]`` torque in N·m.

        Returns:
          ``(state, obs: [SIZE * SIZE * FRAMES], reward, terminated, truncated)``.
        """
        pstate, _, reward, terminated, truncated = pendulum.step(state.pendulum, action)
        u = jnp.clip(jnp.asarray(action, jnp.float32)[0], -MAX_TORQUE, MAX_TORQUE)
        drawn = frame(pstate.theta, u, jnp.ones((), bool))
        frames = jnp.concatenate([state.frames[..., 1:], drawn[..., None]], axis=-1)
        return PixelState(pstate, frames), observe(frames), reward, terminated, truncated

    spec = JaxEnvSpec(
        env_id=ENV_ID, obs_dim=SIZE * SIZE * FRAMES, act_dim=pendulum.act_dim,
        action_low=pendulum.action_low, action_high=pendulum.action_high,
        max_episode_steps=pendulum.max_episode_steps, eval_starts=eval_starts,
        reset_to_start=reset_to_start, extra_metrics={},
    )
    return JaxEnv(reset, step, spec)
