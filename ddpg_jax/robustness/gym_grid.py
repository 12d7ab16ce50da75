"""A robustness grid on any Gymnasium environment, through wrappers.

Each cell is ``evaluation.evaluate`` (the run's usual evaluation, episode ``i`` from
``reset(seed=eval_seed + i)``) with each episode's environment wrapped:
``TransformObservation`` adds the observation noise and ``TransformAction`` the action
noise (Gymnasium's wrappers), ``ActionDelay`` (ours: Gymnasium has ``DelayObservation``,
an old observation, and ``StickyAction``, a random repeat, but nothing that applies the
action k steps late) the latency. The noise of episode ``i`` comes from
``numpy.random.default_rng([eval_seed, i])``, the same in every cell and run. The
conditions and their order are ``envs.perturbed``'s: noise on the policy's action, then
the delay.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from ddpg_jax.evaluation import evaluate


class ActionDelay(gym.Wrapper):
    """Applies each action ``latency`` steps late; until then the midpoint of the action
    bounds (zero torque for Pendulum). ``latency=0`` is the environment itself."""

    def __init__(self, env: gym.Env, latency: int):
        super().__init__(env)
        self.latency = int(latency)
        space = env.action_space
        self._idle = ((space.low + space.high) / 2).astype(space.dtype)
        self._queue: deque = deque()

    def reset(self, **kwargs):
        self._queue = deque([self._idle.copy() for _ in range(self.latency)])
        return self.env.reset(**kwargs)

    def step(self, action):
        self._queue.append(np.asarray(action, self._idle.dtype))
        return self.env.step(self._queue.popleft())


def wrapper(cell: dict[str, float], eval_seed: int) -> Callable[[gym.Env, int], gym.Env]:
    """``wrap(env, i)`` for ``evaluation.evaluate``: ``cell``'s conditions around episode
    ``i``'s environment."""

    def wrap(env: gym.Env, i: int) -> gym.Env:
        rng = np.random.default_rng([eval_seed, i])
        space = env.action_space
        half = (space.high - space.low) / 2
        env = ActionDelay(env, int(cell["latency"]))
        if cell["action_noise"]:
            sigma = cell["action_noise"]
            env = gym.wrappers.TransformAction(
                env, lambda a: np.clip(a + sigma * half * rng.standard_normal(a.shape), space.low,
                                       space.high).astype(space.dtype), space)
        if cell["obs_noise"]:
            sigma, obs_space = cell["obs_noise"], env.observation_space
            env = gym.wrappers.TransformObservation(
                env, lambda o: (o + sigma * rng.standard_normal(o.shape)).astype(o.dtype), obs_space)
        return env

    return wrap


def grid_returns(policy: Any, env_id: str, cells: list[dict[str, float]], episodes: int,
                 eval_seed: int) -> np.ndarray:
    """``[C, episodes]``: each cell's episode returns in Gymnasium."""
    return np.asarray([evaluate(policy, env_id, episodes, eval_seed, wrap=wrapper(cell, eval_seed))["returns"]
                       for cell in cells], np.float64)
