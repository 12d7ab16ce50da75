"""Gymnasium environments, checked at construction so bad ids fail with one clear line."""

from __future__ import annotations

from typing import NamedTuple

import gymnasium as gym
import numpy as np


class EnvSpec(NamedTuple):
    """What the agent needs to know of an environment."""

    obs_dim: int
    act_dim: int
    action_low: np.ndarray  # [act_dim]
    action_high: np.ndarray  # [act_dim]


def make_env(env_id: str, render_mode: str | None = None) -> tuple[gym.Env, EnvSpec]:
    """Makes ``env_id`` and checks that DDPG can drive it.

    Raises:
      ValueError: unknown id, or an observation/action space DDPG cannot use (the
        action space must be a bounded, flat ``Box``).
    """
    try:
        env = gym.make(env_id, render_mode=render_mode)
    except gym.error.Error as e:
        raise ValueError(
            f"env_id={env_id!r} is not a registered Gymnasium environment ({e}); "
            "allowed: an id with a continuous Box action space, e.g. 'Pendulum-v1'"
        ) from None
    act_space, obs_space = env.action_space, env.observation_space
    if not isinstance(act_space, gym.spaces.Box):
        env.close()
        raise ValueError(
            f"env_id={env_id!r} has action space {act_space}; allowed: a continuous Box "
            "action space (DDPG outputs real-valued actions)"
        )
    if len(act_space.shape) != 1 or not (
        np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))
    ):
        env.close()
        raise ValueError(
            f"env_id={env_id!r} has action space {act_space}; allowed: a flat Box with finite bounds"
        )
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        env.close()
        raise ValueError(
            f"env_id={env_id!r} has observation space {obs_space}; allowed: a flat Box"
        )
    spec = EnvSpec(
        obs_dim=int(obs_space.shape[0]),
        act_dim=int(act_space.shape[0]),
        action_low=np.asarray(act_space.low, np.float64),
        action_high=np.asarray(act_space.high, np.float64),
    )
    return env, spec


def scale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Maps an actor output ``a ∈ [-1, 1]^A`` to ``low + (a + 1)/2 · (high - low)``."""
    return (low + (np.asarray(action, np.float64) + 1.0) * 0.5 * (high - low)).astype(np.float32)


def pendulum_angle(obs: np.ndarray) -> np.ndarray:
    """θ in (-π, π] from Pendulum's observation ``[cos θ, sin θ, θ̇]`` (0 is upright)."""
    obs = np.asarray(obs)
    return np.arctan2(obs[..., 1], obs[..., 0])
