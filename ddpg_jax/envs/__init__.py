"""Environment helpers: checked construction, action scaling, Pendulum's angle, and
snapshots of an environment's RNG and episode state as data, and pixel observations."""

from ddpg_jax.envs.gym_env import (
    EnvSpec,
    EnvStep,
    can_snapshot_mid_episode,
    env_snapshot,
    make_env,
    pendulum_angle,
    restore_env,
    scale_action,
    step_env,
)
from ddpg_jax.envs.pendulum_jax import Pendulum, PendulumState, make_pendulum
from ddpg_jax.envs.pixels import pixels_id

__all__ = [
    "EnvSpec",
    "EnvStep",
    "Pendulum",
    "PendulumState",
    "can_snapshot_mid_episode",
    "env_snapshot",
    "make_env",
    "make_pendulum",
    "pendulum_angle",
    "pixels_id",
    "restore_env",
    "scale_action",
    "step_env",
]
