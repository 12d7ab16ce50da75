"""Gymnasium's ``Pendulum-v1`` as pure JAX functions, for loops that run under ``jit``,
``lax.scan`` and ``vmap``.

Reference: Gymnasium 1.4.0, ``gymnasium/envs/classic_control/pendulum.py`` (``PendulumEnv``)
wrapped in its registered 200-step ``TimeLimit``. The constants, the dynamics (semi-implicit
Euler, the torque clipped to ``max_torque``, the new θ̇ clipped to ``max_speed``), the
reward (on the state before the step), the observation ``[cos θ, sin θ, θ̇]`` and the start
distribution are Gymnasium's. The time limit is a step counter in the state, reported as
``truncated``; Pendulum never terminates. As in Gymnasium, θ is not wrapped: it is the
angle from upright, accumulated over the episode, so a Gymnasium state copied into
``reset_to`` (or out of a ``PendulumState``) means the same in both; in float32 that
copy rounds θ to the resolution of its magnitude, which coarsens as a spinning pendulum
accumulates turns.

The step is written for one environment; ``vmap`` it for many. There is no automatic reset:
the caller resets where ``truncated`` says the episode ended.

``make_pendulum_env`` is the same environment behind the loops' interface
(``jax_env.JaxEnv``), with Gymnasium's evaluation starts and Pendulum's extra evaluation
metrics (``EXTRA_METRICS``), which the host loop's evaluation records too.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.envs.jax_env import JaxEnv, JaxEnvSpec, StateEnv

MAX_SPEED = 8.0
MAX_TORQUE = 2.0
DT = 0.05
MASS = 1.0
LENGTH = 1.0
MAX_EPISODE_STEPS = 200
START_THETA = math.pi  # reset draws θ ~ U(-START_THETA, START_THETA)
START_THETADOT = 1.0  # and θ̇ ~ U(-START_THETADOT, START_THETADOT)
UPRIGHT_RAD = math.pi / 18  # 10°: "upright" for the evaluation's upright share

# 2π split Cody-Waite style: the high part has few mantissa bits, so k · _TWO_PI_HI is exact
# and x - k · _TWO_PI_HI loses nothing. In float32 a plain (x + π) % 2π - π rounds x + π
# (half an ulp of θ) and carries k times the rounding of 2π, both of which grow with |θ|,
# and θ reaches tens of radians when the pendulum spins.
_TWO_PI_HI = 6.28125
_TWO_PI_LO = 2.0 * math.pi - _TWO_PI_HI


class PendulumState(NamedTuple):
    """One pendulum's state (a pytree; batch it by ``vmap``).

    Attributes:
      theta: ``[]`` angle from upright in radians, not wrapped (Gymnasium's ``state[0]``).
      thetadot: ``[]`` angular velocity in rad/s (Gymnasium's ``state[1]``).
      t: ``[]`` int32, steps taken in this episode (Gymnasium's ``TimeLimit`` count).
    """

    theta: jax.Array
    thetadot: jax.Array
    t: jax.Array


Pendulum = StateEnv  # the JAX ``Pendulum-v1``'s functions and constants


def angle_normalize(x: jax.Array) -> jax.Array:
    """``x`` wrapped to [-π, π], as Gymnasium's ``angle_normalize`` (up to the sign at ±π,
    which its one use, a square, does not see).

    Args:
      x: angles in radians, any shape and float dtype.

    Returns:
      Angles of the same shape and dtype, ``x - 2πk`` for the nearest integer ``k``.
    """
    k = jnp.round(x / (2.0 * math.pi))
    return (x - k * _TWO_PI_HI) - k * _TWO_PI_LO


def make_pendulum(
    g: float = 10.0, max_episode_steps: int = MAX_EPISODE_STEPS, dtype: Any = jnp.float32
) -> Pendulum:
    """Builds Gymnasium's ``Pendulum-v1`` as pure functions.

    Reference: Gymnasium's ``PendulumEnv`` (``gym.make("Pendulum-v1", g=g)``), with its
    ``TimeLimit`` as the step counter ``PendulumState.t``.

    Args:
      g: gravitational acceleration in m/s² (Gymnasium's ``g``).
      max_episode_steps: the step at which ``truncated`` becomes true.
      dtype: float dtype of the state, observation and reward (float64 needs
        ``jax_enable_x64``).

    Returns:
      A ``Pendulum``.

    Raises:
      ValueError: ``g`` not finite, or ``max_episode_steps`` below 1.
    """
    if not math.isfinite(g):
        raise ValueError(f"g={g!r} is not finite; allowed: a finite float (Gymnasium's 10.0)")
    if int(max_episode_steps) != max_episode_steps or max_episode_steps < 1:
        raise ValueError(
            f"max_episode_steps={max_episode_steps!r}; allowed: an integer >= 1 "
            f"(Pendulum-v1's is {MAX_EPISODE_STEPS})"
        )
    max_episode_steps = int(max_episode_steps)
    dtype = jnp.dtype(dtype)
    gravity_term = 3.0 * g / (2.0 * LENGTH)
    torque_term = 3.0 / (MASS * LENGTH**2)
    start_high = jnp.array([START_THETA, START_THETADOT], dtype)

    def observe(state):
        """``[cos θ, sin θ, θ̇]``, ``[3]``, Gymnasium's ``_get_obs``."""
        return jnp.stack([jnp.cos(state.theta), jnp.sin(state.theta), state.thetadot])

    def reset_to(theta, thetadot, t=0):
        """A given state and its observation.

        Args:
          theta: ``[]`` angle from upright (radians), e.g. a Gymnasium ``state[0]``.
          thetadot: ``[]`` angular velocity (rad/s).
          t: ``[]`` steps already taken in the episode.

        Returns:
          ``(state, obs: [3])``.
        """
        state = PendulumState(
            jnp.asarray(theta, dtype), jnp.asarray(thetadot, dtype), jnp.asarray(t, jnp.int32)
        )
        return state, observe(state)

    def reset(key):
        """A start state, θ ~ U(-π, π), θ̇ ~ U(-1, 1), and its observation.

        Args:
          key: a PRNG key.

        Returns:
          ``(state, obs: [3])``.
        """
        theta, thetadot = jax.random.uniform(key, (2,), dtype, -start_high, start_high)
        return reset_to(theta, thetadot)

    def step(state, action):
        """One step of Gymnasium's ``PendulumEnv.step`` and its ``TimeLimit``.

        Args:
          state: a ``PendulumState``.
          action: ``[1]`` torque in the environment's units (``action_low`` to
            ``action_high``); values beyond ``±max_torque`` are clipped, as Gymnasium does.

        Returns:
          ``(state, obs: [3], reward: [], terminated: [] bool, truncated: [] bool)``; the
          reward ``-(angle_normalize(θ)² + 0.1 θ̇² + 0.001 u²)`` is for the state before the
          step, ``terminated`` is always false and ``truncated`` is true from the
          ``max_episode_steps``-th step of the episode on.
        """
        return _step(state, action, dtype, MAX_TORQUE, gravity_term, torque_term, max_episode_steps)

    return Pendulum(
        reset=reset,
        reset_to=reset_to,
        step=step,
        observe=observe,
        obs_dim=3,
        act_dim=1,
        action_low=np.full((1,), -MAX_TORQUE, dtype),
        action_high=np.full((1,), MAX_TORQUE, dtype),
        max_episode_steps=max_episode_steps,
    )


def _step(state, action, dtype, max_torque, gravity_term, torque_term, max_episode_steps):
    """Gymnasium's step with the torque limit and the two terms of θ̈ given (Python
    floats for the nominal pendulum, traced arrays for ``step_with``)."""
    th, thdot = state.theta, state.thetadot
    u = jnp.clip(jnp.asarray(action, dtype), -max_torque, max_torque)[0]
    costs = angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2
    new_thdot = thdot + (gravity_term * jnp.sin(th) + torque_term * u) * DT
    new_thdot = jnp.clip(new_thdot, -MAX_SPEED, MAX_SPEED)
    new_th = th + new_thdot * DT
    new_state = PendulumState(new_th, new_thdot, state.t + 1)
    terminated = jnp.zeros((), jnp.bool_)
    truncated = new_state.t >= max_episode_steps
    observation = jnp.stack([jnp.cos(new_th), jnp.sin(new_th), new_thdot])
    return new_state, observation, -costs, terminated, truncated


def make_step_with(max_episode_steps: int = MAX_EPISODE_STEPS, dtype: Any = jnp.float32):
    """``step_with(params, state, action)``: ``make_pendulum``'s step with the physical
    parameters as (traced) arguments, so that a grid of them vmaps.

    ``params`` maps ``mass``, ``length``, ``gravity`` and ``max_torque`` (``env_params.
    PHYSICAL``'s names for Gymnasium's ``m``, ``l``, ``g``, ``max_torque``) to ``[]``
    arrays. The action is clipped at ``max_torque``; the reward's torque cost is on the
    clipped torque, as Gymnasium's.
    """
    dtype = jnp.dtype(dtype)

    def step_with(params, state, action):
        mass, length = (jnp.asarray(params[k], dtype) for k in ("mass", "length"))
        gravity, max_torque = (jnp.asarray(params[k], dtype) for k in ("gravity", "max_torque"))
        gravity_term = 3.0 * gravity / (2.0 * length)
        torque_term = 3.0 / (mass * length**2)
        return _step(state, action, dtype, max_torque, gravity_term, torque_term, max_episode_steps)

    return step_with


def _upright(obs, action, xp):
    """1 where |θ| < 10° in the state the action is taken in (θ from ``[cos θ, sin θ, θ̇]``)."""
    return xp.abs(xp.arctan2(obs[..., 1], obs[..., 0])) < UPRIGHT_RAD


def _abs_torque(obs, action, xp):
    """|torque| as applied (N·m, Pendulum's bounds are ±2)."""
    return xp.mean(xp.abs(action), axis=-1)


# Named ``pendulum_*`` so they are never mistaken for metrics of another task.
EXTRA_METRICS = {"pendulum_upright_share": _upright, "pendulum_mean_abs_torque": _abs_torque}


def eval_starts(episodes: int, eval_seed: int) -> np.ndarray:
    """``[episodes, 2]`` (θ, θ̇) of Gymnasium's ``reset(seed=eval_seed + i)``, read on the host."""
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    starts = []
    for i in range(episodes):
        env.reset(seed=eval_seed + i)
        starts.append(np.asarray(env.unwrapped.state, np.float64))
    env.close()
    return np.stack(starts)


def make_pendulum_env(dtype: Any = jnp.float32) -> JaxEnv:
    """``Pendulum-v1`` (``make_pendulum``) behind the loops' interface, ``jax_env.JaxEnv``."""
    env = make_pendulum(dtype=dtype)
    spec = JaxEnvSpec(
        env_id="Pendulum-v1", obs_dim=env.obs_dim, act_dim=env.act_dim,
        action_low=env.action_low, action_high=env.action_high,
        max_episode_steps=env.max_episode_steps, eval_starts=eval_starts,
        reset_to_start=lambda start: env.reset_to(start[0], start[1]),
        extra_metrics=EXTRA_METRICS,
    )
    return JaxEnv(env.reset, env.step, spec)
