"""Environment helpers: checked construction, action scaling, Pendulum's angle, and
snapshots of an environment's RNG and episode state as data."""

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

__all__ = [
    "EnvSpec",
    "EnvStep",
    "can_snapshot_mid_episode",
    "env_snapshot",
    "make_env",
    "pendulum_angle",
    "restore_env",
    "scale_action",
    "step_env",
]
