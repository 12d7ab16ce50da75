"""Test helper: a probe JAX environment whose episodes terminate early, with a time
limit of 4 steps, and its Gymnasium twin, both registered under ``ENV_ID``; and a plain
Python re-computation of the episodes a run of it has.

The reward ``u (t + 1)`` and the episode's end depend only on ``u``, drawn at each reset,
never on the action, so the episodes follow from the keys the scan spends alone.
"""

from __future__ import annotations

import math

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.envs import JaxEnv, JaxEnvSpec, register_jax_env
from ddpg_jax.ondevice.scan import ENV_KEY_STREAM

ENV_ID = "ProbeCountdown-v0"
TIME_LIMIT = 4


def terminates_at(u):
    """The step at which an episode with start ``u`` terminates: 2, 3, 4 or 5 (5 never
    comes: the time limit truncates it at 4)."""
    return 2 + math.floor(float(np.float32(u) * np.float32(4)))


def make_probe(dtype=jnp.float32) -> JaxEnv:
    """State ``(u, t)``: ``u ~ U(0, 1)`` drawn at reset; the reward ``u (t + 1)`` and the
    end do not depend on the action, so a Python loop can recompute every episode."""

    def observe(u, t):
        return jnp.stack([u, t.astype(dtype) / 10])

    def reset_to(u):
        u, t = jnp.asarray(u, dtype), jnp.zeros((), jnp.int32)
        return (u, t), observe(u, t)

    def reset(key):
        return reset_to(jax.random.uniform(key, (), dtype))

    def step(state, action):
        u, t = state
        t = t + 1
        reward = u * t.astype(dtype) + 0 * action[0]
        terminated = t >= 2 + jnp.floor(u * 4).astype(jnp.int32)
        return (u, t), observe(u, t), reward, terminated, t >= TIME_LIMIT

    spec = JaxEnvSpec(
        env_id=ENV_ID, obs_dim=2, act_dim=1, action_low=np.full(1, -1.0, np.float32),
        action_high=np.full(1, 1.0, np.float32), max_episode_steps=TIME_LIMIT,
        eval_starts=lambda episodes, seed: eval_u(seed, episodes),
        reset_to_start=reset_to,
        extra_metrics={"probe_mean_u": lambda obs, action, xp: obs[..., 0]},
    )
    return JaxEnv(reset, step, spec)


def eval_u(seed: int, episodes: int) -> np.ndarray:
    """``u`` of ``reset(seed=seed + i)``, ``i < episodes``."""
    return np.asarray([(3 * (seed + i) % 7) / 7 for i in range(episodes)], np.float64)


class ProbeGym(gym.Env):
    """The probe in Gymnasium, for the final evaluation: ``reset(seed=s)`` starts at
    ``u = (3 s mod 7) / 7``, as ``eval_starts``."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.u, self.t = np.float32(eval_u(seed or 0, 1)[0]), 0
        return np.asarray([self.u, 0.0], np.float32), {}

    def step(self, action):
        self.t += 1
        reward = float(self.u * np.float32(self.t))
        obs = np.asarray([self.u, np.float32(self.t) / np.float32(10)], np.float32)
        return obs, reward, self.t >= terminates_at(self.u), False, {}


gym.register(ENV_ID, entry_point=ProbeGym, max_episode_steps=TIME_LIMIT)
register_jax_env(ENV_ID, make_probe)

CONFIG = Config(env_id=ENV_ID, total_steps=60, hidden_sizes=(8,), buffer_size=200, batch_size=8,
                learning_starts=16, eval_every=20, eval_episodes=3, log_every=10,
                checkpoint_every=20)


def python_episodes(seed: int, total_steps: int) -> list[tuple[int, float, int]]:
    """``(end step, return, length)`` of each episode finished by ``total_steps``, from the
    keys the scan spends (one split of the environment's key per reset)."""
    key = jax.random.fold_in(jax.random.PRNGKey(seed), ENV_KEY_STREAM)
    episodes, step = [], 0
    while True:
        key, reset_key = jax.random.split(key)
        u = np.float32(jax.random.uniform(reset_key, (), jnp.float32))
        length = min(terminates_at(u), TIME_LIMIT)
        ret = np.float32(0)
        for t in range(1, length + 1):
            ret = np.float32(ret + u * np.float32(t))
        step += length
        if step > total_steps:
            return episodes
        episodes.append((step, float(ret), length))


