"""Environment helpers: checked construction, action scaling, Pendulum's angle."""

from ddpg_jax.envs.gym_env import EnvSpec, make_env, pendulum_angle, scale_action

__all__ = ["EnvSpec", "make_env", "pendulum_angle", "scale_action"]
