"""The interface of a JAX environment, for loops under ``jit``, ``lax.scan`` and ``vmap``.

A ``JaxEnv`` is two pure functions and a spec (gymnax's and Brax's shape):

- ``reset(key) -> (state, obs)``: a start state (any pytree) and its observation;
- ``step(state, action) -> (state, obs, reward, terminated, truncated)``: one step, the
  action in the environment's units; the time limit is counted in the state and reported
  as ``truncated``. There is no automatic reset: the caller resets where either flag says
  the episode ended.

Both are written for one environment; ``vmap`` them for many. The ``JaxEnvSpec`` holds the
sizes and bounds an agent needs, the time limit, the evaluation's fixed starts (those of
Gymnasium's ``reset(seed=eval_seed + i)``, so that an evaluation on the device and one in
Gymnasium see the same episodes) and the environment's extra evaluation metrics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

# One extra metric: (observations [..., obs_dim], each the state its action was taken in;
# actions [..., act_dim] as applied to the environment; the array module, numpy or
# jax.numpy) -> the per-step value [...]. The episode's metric is its mean over the
# episode's steps; an evaluation reports the mean over its episodes.
StepMetric = Callable[[Any, Any, Any], Any]


class JaxEnvSpec(NamedTuple):
    """What a loop needs to know of a JAX environment besides ``reset`` and ``step``.

    Attributes:
      env_id: the Gymnasium id this environment reproduces.
      obs_dim, act_dim: observation and action sizes (``EnvSpec``'s meaning).
      action_low, action_high: ``[act_dim]`` bounds of the environment's action.
      max_episode_steps: the time limit (an evaluation runs at most this many steps).
      eval_starts: ``(episodes, eval_seed) -> starts``, a pytree of host arrays with a
        leading ``[episodes]`` axis: the states of Gymnasium's ``reset(seed=eval_seed + i)``.
      reset_to_start: ``start -> (state, obs)`` for one entry of ``eval_starts`` (pure).
      extra_metrics: name -> ``StepMetric``, in the order they are recorded.
    """

    env_id: str
    obs_dim: int
    act_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    max_episode_steps: int
    eval_starts: Callable[[int, int], Any]
    reset_to_start: Callable[[Any], tuple[Any, jax.Array]]
    extra_metrics: dict[str, StepMetric]


class JaxEnv(NamedTuple):
    """``reset(key) -> (state, obs)``, ``step(state, action) -> (state, obs, reward,
    terminated, truncated)`` and the ``spec``."""

    reset: Callable[[jax.Array], tuple[Any, jax.Array]]
    step: Callable[[Any, jax.Array], tuple[Any, jax.Array, jax.Array, jax.Array, jax.Array]]
    spec: JaxEnvSpec


class StateEnv(NamedTuple):
    """A JAX port of a Gymnasium task with a plain state (Pendulum, MountainCar): pure
    functions and the constants an agent needs; its module's ``make_*_env`` wraps it in
    the ``JaxEnv`` interface.

    ``reset(key) -> (state, obs)``, ``reset_to(*state_values, t=0) -> (state, obs)`` (the
    values of Gymnasium's ``unwrapped.state``), ``step(state, action) -> (state, obs,
    reward, terminated, truncated)``, ``observe(state) -> obs``. ``obs_dim``, ``act_dim``,
    ``action_low`` and ``action_high`` have the names and meaning of ``EnvSpec``'s fields.
    """

    reset: Any
    reset_to: Any
    step: Any
    observe: Any
    obs_dim: int
    act_dim: int
    action_low: np.ndarray  # [act_dim]
    action_high: np.ndarray  # [act_dim]
    max_episode_steps: int


def jax_env_template(env: JaxEnv) -> dict[str, Any]:
    """The shapes of what a checkpoint stores of a JAX environment: ``{"state", "key"}``."""
    state, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    return {"state": state, "key": jax.ShapeDtypeStruct((2,), jnp.uint32)}


def episode_metrics(metrics: dict[str, StepMetric], obs: Sequence[np.ndarray],
                    actions: Sequence[np.ndarray]) -> dict[str, float]:
    """One episode's extra metrics on the host: each metric's mean over the steps.

    Args:
      metrics: name -> ``StepMetric``.
      obs: ``[T, obs_dim]``, the states the actions were taken in.
      actions: ``[T, act_dim]``, as applied.
    """
    if not metrics:  # most environments have none, and then record no steps
        return {}
    obs, actions = np.stack(obs), np.stack(actions)
    out = {}
    for name, metric in metrics.items():
        values = metric(obs, actions, np)
        out[name] = sum(float(v) for v in values) / len(values)
    return out
