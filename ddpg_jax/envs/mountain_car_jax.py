"""Gymnasium's ``MountainCarContinuous-v0`` as pure JAX functions, for loops that run under
``jit``, ``lax.scan`` and ``vmap``.

Reference: Gymnasium 1.4.0, ``gymnasium/envs/classic_control/continuous_mountain_car.py``
(``Continuous_MountainCarEnv``) wrapped in its registered 999-step ``TimeLimit``. The
constants, the dynamics (the force clipped to ``[-1, 1]`` times ``POWER``, gravity
``-0.0025 cos 3x``, the new velocity clipped to ``±MAX_SPEED``, the new position clipped to
``[MIN_POSITION, MAX_POSITION]``, the inelastic left wall), the terminal goal and the
reward are Gymnasium's, in its order of operations. The reward is ``-0.1 a²`` of the action
as given (Gymnasium squares the unclipped action), plus 100 on the step that reaches the
goal: ``terminated`` where the new position is at least ``GOAL_POSITION`` and the new
velocity at least ``goal_velocity``. The time limit is a step counter in the state, reported
as ``truncated``. The observation is the state ``[position, velocity]``.

Gymnasium holds the state in float32 after the first step (its start is float64) and does
the step's arithmetic in float32 with Python floats as weak scalars, except ``cos``, which
it takes in float64; so the float32 environment here rounds as Gymnasium does but for that
``cos`` term, and the float64 one is Gymnasium's arithmetic without float32's rounding.

The step is written for one environment; ``vmap`` it for many. There is no automatic reset:
the caller resets where ``terminated`` or ``truncated`` says the episode ended.

``make_mountain_car_env`` is the same environment behind the loops' interface
(``jax_env.JaxEnv``), with Gymnasium's evaluation starts; it has no extra metrics (an
episode's return says whether it reached the goal: above 0 exactly when it did).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.envs.jax_env import JaxEnv, JaxEnvSpec, StateEnv

ENV_ID = "MountainCarContinuous-v0"
MIN_ACTION = -1.0
MAX_ACTION = 1.0
MIN_POSITION = -1.2
MAX_POSITION = 0.6
MAX_SPEED = 0.07
GOAL_POSITION = 0.45
GOAL_VELOCITY = 0.0  # Gymnasium's default ``goal_velocity``
POWER = 0.0015
GRAVITY = 0.0025  # the slope's pull is -GRAVITY · cos(3 x)
GOAL_REWARD = 100.0
ACTION_COST = 0.1  # the reward is -ACTION_COST · a² per step
MAX_EPISODE_STEPS = 999
START_LOW, START_HIGH = -0.6, -0.4  # reset draws the position from U(START_LOW, START_HIGH)


class MountainCarState(NamedTuple):
    """One car's state (a pytree; batch it by ``vmap``).

    Attributes:
      position: ``[]`` position along the x-axis (Gymnasium's ``state[0]``).
      velocity: ``[]`` velocity (Gymnasium's ``state[1]``).
      t: ``[]`` int32, steps taken in this episode (Gymnasium's ``TimeLimit`` count).
    """

    position: jax.Array
    velocity: jax.Array
    t: jax.Array


MountainCar = StateEnv  # the JAX ``MountainCarContinuous-v0``'s functions and constants


def make_mountain_car(goal_velocity: float = GOAL_VELOCITY,
                      max_episode_steps: int = MAX_EPISODE_STEPS,
                      dtype: Any = jnp.float32) -> MountainCar:
    """Builds Gymnasium's ``MountainCarContinuous-v0`` as pure functions.

    Reference: Gymnasium's ``Continuous_MountainCarEnv``
    (``gym.make("MountainCarContinuous-v0", goal_velocity=goal_velocity)``), with its
    ``TimeLimit`` as the step counter ``MountainCarState.t``.

    Args:
      goal_velocity: the least velocity at the goal that ends the episode (Gymnasium's
        ``goal_velocity``).
      max_episode_steps: the step at which ``truncated`` becomes true.
      dtype: float dtype of the state, observation and reward (float64 needs
        ``jax_enable_x64``).

    Returns:
      A ``MountainCar``.

    Raises:
      ValueError: ``goal_velocity`` not finite, or ``max_episode_steps`` below 1.
    """
    if not math.isfinite(goal_velocity):
        raise ValueError(f"goal_velocity={goal_velocity!r} is not finite; allowed: a finite "
                         f"float (Gymnasium's {GOAL_VELOCITY})")
    if int(max_episode_steps) != max_episode_steps or max_episode_steps < 1:
        raise ValueError(f"max_episode_steps={max_episode_steps!r}; allowed: an integer >= 1 "
                         f"({ENV_ID}'s is {MAX_EPISODE_STEPS})")
    max_episode_steps = int(max_episode_steps)
    dtype = jnp.dtype(dtype)

    def observe(state):
        """``[position, velocity]``, ``[2]``, Gymnasium's state."""
        return jnp.stack([state.position, state.velocity])

    def reset_to(position, velocity, t=0):
        """A given state and its observation.

        Args:
          position: ``[]``, e.g. a Gymnasium ``state[0]``.
          velocity: ``[]``, e.g. a Gymnasium ``state[1]``.
          t: ``[]`` steps already taken in the episode.

        Returns:
          ``(state, obs: [2])``.
        """
        state = MountainCarState(jnp.asarray(position, dtype), jnp.asarray(velocity, dtype),
                                 jnp.asarray(t, jnp.int32))
        return state, observe(state)

    def reset(key):
        """A start state, position ~ U(-0.6, -0.4) and velocity 0, and its observation.

        Args:
          key: a PRNG key.

        Returns:
          ``(state, obs: [2])``.
        """
        position = jax.random.uniform(key, (), dtype, START_LOW, START_HIGH)
        return reset_to(position, jnp.zeros((), dtype))

    def step(state, action):
        """One step of Gymnasium's ``Continuous_MountainCarEnv.step`` and its ``TimeLimit``.

        Args:
          state: a ``MountainCarState``.
          action: ``[1]`` force in the environment's units (``action_low`` to
            ``action_high``); values beyond ``[-1, 1]`` are clipped for the dynamics, as
            Gymnasium does, but the reward's cost is of the action as given.

        Returns:
          ``(state, obs: [2], reward: [], terminated: [] bool, truncated: [] bool)``:
          ``terminated`` where the car reaches the goal (position ``>= GOAL_POSITION`` with
          velocity ``>= goal_velocity``), the reward ``-0.1 a²`` plus 100 there, and
          ``truncated`` true from the ``max_episode_steps``-th step of the episode on.
        """
        a = jnp.asarray(action, dtype)[0]
        force = jnp.clip(a, MIN_ACTION, MAX_ACTION)
        velocity = state.velocity + (force * POWER - GRAVITY * jnp.cos(3 * state.position))
        velocity = jnp.clip(velocity, -MAX_SPEED, MAX_SPEED)
        position = jnp.clip(state.position + velocity, MIN_POSITION, MAX_POSITION)
        # The left wall is inelastic: a car stopped by it loses its leftward velocity.
        velocity = jnp.where((position == MIN_POSITION) & (velocity < 0), 0, velocity)
        terminated = (position >= GOAL_POSITION) & (velocity >= goal_velocity)
        reward = jnp.where(terminated, GOAL_REWARD, 0.0).astype(dtype) - a**2 * ACTION_COST
        new_state = MountainCarState(position, velocity, state.t + 1)
        truncated = new_state.t >= max_episode_steps
        return new_state, observe(new_state), reward, terminated, truncated

    return MountainCar(
        reset=reset,
        reset_to=reset_to,
        step=step,
        observe=observe,
        obs_dim=2,
        act_dim=1,
        action_low=np.full((1,), MIN_ACTION, dtype),
        action_high=np.full((1,), MAX_ACTION, dtype),
        max_episode_steps=max_episode_steps,
    )


def eval_starts(episodes: int, eval_seed: int) -> np.ndarray:
    """``[episodes, 2]`` (position, velocity) of Gymnasium's ``reset(seed=eval_seed + i)``,
    read on the host."""
    import gymnasium as gym

    env = gym.make(ENV_ID)
    starts = []
    for i in range(episodes):
        env.reset(seed=eval_seed + i)
        starts.append(np.asarray(env.unwrapped.state, np.float64))
    env.close()
    return np.stack(starts)


def make_mountain_car_env(dtype: Any = jnp.float32) -> JaxEnv:
    """``MountainCarContinuous-v0`` (``make_mountain_car``) behind the loops' interface,
    ``jax_env.JaxEnv``."""
    env = make_mountain_car(dtype=dtype)
    spec = JaxEnvSpec(
        env_id=ENV_ID, obs_dim=env.obs_dim, act_dim=env.act_dim,
        action_low=env.action_low, action_high=env.action_high,
        max_episode_steps=env.max_episode_steps, eval_starts=eval_starts,
        reset_to_start=lambda start: env.reset_to(start[0], start[1]),
        extra_metrics={},
    )
    return JaxEnv(env.reset, env.step, spec)
