"""A JAX environment under perturbed conditions, the conditions part of its state.

``make_perturbed(env_id, env, max_latency)`` wraps a ``JaxEnv`` so that each state
carries a ``Condition`` (``env_params``' names: observation noise, action noise, action
latency and, where the environment has them, its physical parameters) as arrays. Because
the condition is data, not a constant of the compiled step, one compiled step serves any
condition: a robustness grid vmaps over conditions, and domain randomization draws one
per episode at reset.

The step, for the policy's action ``a`` in the environment's units:
``a' = clip(a + action_noise · (high - low)/2 · ε, low, high)`` (σ in the policy's
[-1, 1] units), the environment steps with the ``a'`` of ``latency`` steps before (the
midpoint of the bounds before there is one), and the policy sees ``obs + obs_noise · ε``.
The noise keys are split from a key in the state, so an episode's noise is fixed by its
reset key.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.env_params import physical
from ddpg_jax.envs.jax_env import JaxEnv
from ddpg_jax.envs.pendulum_jax import make_step_with as pendulum_step_with

# env_id -> (max_episode_steps, dtype) -> step_with(params, state, action)
PHYSICS: dict[str, Callable[..., Any]] = {"Pendulum-v1": pendulum_step_with}


class Condition(NamedTuple):
    """One condition (``[]`` arrays; vmap adds axes): ``obs_noise`` and ``action_noise``
    (σ), ``latency`` (int32 steps) and ``physical`` (name -> value, ``env_params``)."""

    obs_noise: jax.Array
    action_noise: jax.Array
    latency: jax.Array
    physical: dict[str, jax.Array]


class PerturbedState(NamedTuple):
    """The wrapped environment's state, its ``condition``, ``queue [K, act_dim]`` (the
    last K actions as applied after the action noise, newest first) and the noise ``key``."""

    inner: Any
    condition: Condition
    queue: jax.Array
    key: jax.Array


class Perturbed(NamedTuple):
    """``reset_in(condition, start, key) -> (state, obs)`` from one of the spec's
    evaluation starts, ``step`` (the ``JaxEnv`` step), ``nominal()`` (the condition of
    no perturbation) and ``as_env(draw)``: a ``JaxEnv`` whose ``reset(key)`` draws its
    condition with ``draw(key)`` and whose evaluation starts are in ``nominal()``."""

    reset_in: Callable[..., Any]
    step: Callable[..., Any]
    nominal: Callable[[], Condition]
    as_env: Callable[[Callable[[jax.Array], Condition]], JaxEnv]


def make_perturbed(env_id: str, env: JaxEnv, max_latency: int = 0, dtype: Any = jnp.float32) -> Perturbed:
    """Wraps ``env`` (``env_id``'s JAX environment) as above.

    Args:
      env_id: the Gymnasium id (which physical parameters it has, ``env_params.PHYSICAL``).
      env: its JAX environment.
      max_latency: the largest latency a condition will ask for (static: the queue's length).
      dtype: the environment's float dtype.
    """
    spec, dtype = env.spec, jnp.dtype(dtype)
    low, high = jnp.asarray(spec.action_low, dtype), jnp.asarray(spec.action_high, dtype)
    names = physical(env_id)
    inner_step = PHYSICS[env_id](spec.max_episode_steps, dtype) if names else None
    size = max(1, int(max_latency))

    def nominal() -> Condition:
        return Condition(jnp.zeros((), dtype), jnp.zeros((), dtype), jnp.zeros((), jnp.int32),
                         {k: jnp.asarray(v, dtype) for k, v in names.items()})

    def _wrap(condition, inner, obs, key):
        key, noise_key = jax.random.split(key)
        queue = jnp.broadcast_to((low + high) / 2, (size, spec.act_dim)).astype(dtype)
        seen = obs + condition.obs_noise * jax.random.normal(noise_key, obs.shape, dtype)
        return PerturbedState(inner, condition, queue, key), seen

    def reset_in(condition: Condition, start: Any, key: jax.Array):
        inner, obs = spec.reset_to_start(start)
        return _wrap(condition, inner, obs, key)

    def step(state: PerturbedState, action: jax.Array):
        c = state.condition
        key, action_key, obs_key = jax.random.split(state.key, 3)
        noisy = action + c.action_noise * (high - low) / 2 * jax.random.normal(action_key, action.shape, dtype)
        noisy = jnp.clip(noisy, low, high)
        late = state.queue[jnp.clip(c.latency - 1, 0, size - 1)]
        applied = jnp.where(c.latency > 0, late, noisy)
        queue = jnp.concatenate([noisy[None], state.queue[:-1]])
        if inner_step is None:
            inner, obs, reward, terminated, truncated = env.step(state.inner, applied)
        else:
            inner, obs, reward, terminated, truncated = inner_step(c.physical, state.inner, applied)
        seen = obs + c.obs_noise * jax.random.normal(obs_key, obs.shape, dtype)
        return PerturbedState(inner, c, queue, key), seen, reward, terminated, truncated

    def as_env(draw: Callable[[jax.Array], Condition]) -> JaxEnv:
        def reset(key):
            condition_key, env_key, noise_key = jax.random.split(key, 3)
            inner, obs = env.reset(env_key)
            return _wrap(draw(condition_key), inner, obs, noise_key)

        def reset_to_start(start):  # evaluations during training: the nominal condition
            return reset_in(nominal(), start, jax.random.PRNGKey(0))

        return JaxEnv(reset, step, spec._replace(reset_to_start=reset_to_start))

    return Perturbed(reset_in, step, nominal, as_env)


def training_draw(env_id: str, ranges: dict[str, tuple[float, float]], obs_noise: float = 0.0,
                  latency: int = 0, dtype: Any = jnp.float32) -> Callable[[jax.Array], Condition]:
    """``draw(key) -> Condition`` of domain randomization: each parameter in ``ranges``
    uniform in ``[low, high]`` (``env_params.parse_ranges``), the others nominal, with the
    fixed ``obs_noise`` and ``latency``."""
    names, dtype = physical(env_id), jnp.dtype(dtype)

    def draw(key: jax.Array) -> Condition:
        keys = dict(zip(names, jax.random.split(key, max(1, len(names))), strict=False))
        values = {k: (jax.random.uniform(keys[k], (), dtype, *ranges[k]) if k in ranges
                      else jnp.asarray(v, dtype)) for k, v in names.items()}
        return Condition(jnp.asarray(obs_noise, dtype), jnp.zeros((), dtype),
                         jnp.asarray(latency, jnp.int32), values)

    return draw


def training_env(env_id: str, randomize: str = "", obs_noise: float = 0.0, latency: int = 0,
                 dtype: Any = jnp.float32) -> JaxEnv:
    """The JAX environment a run trains in: ``env_id``'s own (``make_jax_env``) where
    ``randomize``, ``obs_noise`` and ``latency`` (``Config``'s ``randomize``,
    ``train_obs_noise``, ``train_latency``) are all off, else it wrapped by
    ``make_perturbed`` with ``training_draw``."""
    from ddpg_jax.env_params import parse_ranges
    from ddpg_jax.envs.registry import make_jax_env

    env = make_jax_env(env_id, dtype)
    if not (randomize or obs_noise or latency):
        return env
    draw = training_draw(env_id, parse_ranges(randomize, env_id), obs_noise, latency, dtype)
    return make_perturbed(env_id, env, latency, dtype).as_env(draw)


def config_training_env(config: Any, dtype: Any = jnp.float32) -> JaxEnv:
    """``training_env`` of a ``Config``'s fields (a pixel run's own environment: ``Config``
    refuses randomize and train_* with pixels)."""
    if config.pixels:
        from ddpg_jax.envs.registry import make_jax_env

        return make_jax_env(config.gym_id, dtype)
    return training_env(config.env_id, config.randomize, config.train_obs_noise,
                        config.train_latency, dtype)
