"""Environments: Gymnasium's (checked construction, action scaling, snapshots of an
environment's RNG and episode state as data, pixel observations) and JAX environments
behind one interface (``JaxEnv``: ``reset``, ``step``, a spec), by Gymnasium id."""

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
from ddpg_jax.envs.jax_env import JaxEnv, JaxEnvSpec, StepMetric, episode_metrics, jax_env_template
from ddpg_jax.envs.pendulum_jax import Pendulum, PendulumState, make_pendulum, make_pendulum_env
from ddpg_jax.envs.pixels import pixels_id
from ddpg_jax.envs.registry import (
    JAX_ENVS,
    check_jax_env,
    extra_metrics,
    make_jax_env,
    register_jax_env,
)

__all__ = [
    "JAX_ENVS",
    "EnvSpec",
    "EnvStep",
    "JaxEnv",
    "JaxEnvSpec",
    "Pendulum",
    "PendulumState",
    "StepMetric",
    "can_snapshot_mid_episode",
    "check_jax_env",
    "env_snapshot",
    "episode_metrics",
    "extra_metrics",
    "jax_env_template",
    "make_env",
    "make_jax_env",
    "make_pendulum",
    "make_pendulum_env",
    "pendulum_angle",
    "pixels_id",
    "register_jax_env",
    "restore_env",
    "scale_action",
    "step_env",
]
