"""The fused train step: one call per environment step, over pytrees, from injected parts.

``make_train_step(agent, buffer, noise, config)`` returns ``TrainStep``. Its
``step(state, transition, policy_obs)`` adds the transition the environment just
produced, samples a batch and updates the agent (once the buffer holds
``learning_starts`` ready items), sets the sampled items' priorities (prioritized
replay), and picks the next exploratory action. The host loop jits it once per run
(``jit_train_step``); an on-device loop can use it as the body of a ``lax.scan``.

The host loop calls it with numpy arrays (``host_transition``) rather than packing the
seven arrays into one flat vector: the pytree call is no slower, so there is no packed
adapter (``experiments/bench/train_speed.py`` compares the two; docs/benchmarks.md).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.agent import Agent, AgentState, UpdateInfo, make_agent
from ddpg_jax.config import Config
from ddpg_jax.hyperparams import Hyperparams, hyperparams_of
from ddpg_jax.noise import Noise, make_noise
from ddpg_jax.replay import Buffer, BufferSample, Transition, make_buffer
from ddpg_jax.schedules import linear_decay

# What the step watches for non-finite values, in the order of ``TrainState.health``.
HEALTH_FIELDS = ("critic_loss", "actor_loss", "q_mean", "action")
# The StepInfo fields a "train" record of metrics.jsonl logs.
LOSS_FIELDS = ("critic_loss", "actor_loss", "q_mean")


class TrainState(NamedTuple):
    """The whole state of a training run that lives on the device."""

    agent: AgentState
    buffer: Any  # the buffer's state: RingState (uniform) or PrioritizedState
    noise: jax.Array
    key: jax.Array
    env_steps: jax.Array  # int32 [], transitions added so far
    # int32 [len(HEALTH_FIELDS)]: the env step at which each watched quantity was first
    # non-finite (0: never). Updated inside the step, so watching for divergence costs
    # no host sync; the loop reads it where it syncs anyway (logging, checkpoints).
    health: jax.Array
    # The float hyperparameters as arrays: vmap over them to train several settings.
    hyper: Hyperparams


class EnvTransition(NamedTuple):
    """One environment step as the train step takes it (no batch axis): obs and next_obs
    ``[obs_dim]``, action ``[act_dim]`` in [-1, 1] (the one the environment got, before
    scaling), reward ``[]``, terminated and truncated ``[]`` (0 or 1, any dtype)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    truncated: jax.Array


class StepInfo(NamedTuple):
    """What one call reports: the last update's scalars (zeros where none ran) and the
    slots it learned from, ``indices [B]`` int32 (-1 where no update ran)."""

    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array
    indices: jax.Array


class StepKeys(NamedTuple):
    """The subkeys of one ``step``: ``carry`` becomes the state's key, ``learn`` samples
    the batch (and, folded with 1, keys the update), ``act`` picks the next action."""

    carry: jax.Array
    learn: jax.Array
    act: jax.Array


class ActKeys(NamedTuple):
    """The subkeys of one action: ``noise`` for the exploration noise, ``uniform`` for
    the warm-up action."""

    noise: jax.Array
    uniform: jax.Array


def step_keys(key: jax.Array) -> StepKeys:
    """Splits the state's key for one ``step``."""
    return StepKeys(*jax.random.split(key, 3))


def first_action_keys(key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Splits the state's key for ``first_action``: ``(carry, act)``."""
    carry, act = jax.random.split(key)
    return carry, act


def act_keys(key: jax.Array) -> ActKeys:
    """Splits an ``act`` key into the noise's and the warm-up draw's."""
    return ActKeys(*jax.random.split(key))


class TrainStep(NamedTuple):
    """``init(key, hyper=None) -> TrainState``; ``first_action(state, obs) -> (state, action, StepInfo)``;
    ``step(state, transition, policy_obs) -> (state, action, StepInfo)``; and the parts.
    With a buffer of ``demo_size > 0``, ``load_demos(state, demos) -> state`` puts the
    demonstrations (an ``EnvTransition`` of leaves ``[demo_size, ...]``) into a new state's
    buffer, before the first step.

    None of the functions is jitted: the caller jits (donating ``state``)."""

    init: Callable[[jax.Array], TrainState]
    first_action: Callable[..., tuple[TrainState, jax.Array, StepInfo]]
    step: Callable[..., tuple[TrainState, jax.Array, StepInfo]]
    agent: Agent
    buffer: Buffer
    noise: Noise
    load_demos: Callable[[TrainState, EnvTransition], TrainState] | None = None


def update_key(learn_key: jax.Array) -> jax.Array:
    """The key of the update within a ``learn`` keyed with ``learn_key`` (which samples the
    batch with ``learn_key`` itself)."""
    return jax.random.fold_in(learn_key, 1)


def learn(agent: Agent, buffer: Buffer, batch_size: int, per_eps: float, key: jax.Array,
          agent_state: AgentState, buffer_state: Any,
          hyper: Hyperparams | None = None) -> tuple[AgentState, UpdateInfo, BufferSample, jax.Array]:
    """One update on a batch that the buffer samples with ``key``, under ``hyper`` (None:
    the values the agent and the buffer were built with).

    Returns:
      ``(agent_state, UpdateInfo, BufferSample, priorities [B])``: the new priorities
      ``|δ| + per_eps`` of the sampled slots, for ``buffer.set_priorities``.
    """
    # agent_state.step, the updates done so far, drives the prioritized buffer's β.
    sample = buffer.sample(key, buffer_state, batch_size, agent_state.step, hyper)
    # The demonstrations are the buffer's first slots (the behaviour-cloning term's mask).
    demos = {"demo_mask": sample.indices < buffer.demo_size} if buffer.demo_size else {}
    agent_state, info = agent.update(update_key(key), agent_state, sample.experience,
                                     sample.weights, hyper, **demos)
    return agent_state, info, sample, jnp.abs(info.td_error) + per_eps


def stored(transition: EnvTransition, dtype, bootstrap_on_truncation: bool) -> Transition:
    """The buffer's item for one environment step, in ``dtype``.

    Truncation is a time limit, not an end of the task: the item bootstraps through it
    (``terminated`` stays 0) unless ``bootstrap_on_truncation`` is off, the tutorial's
    ``done = terminated or truncated``. ``episode_end`` is set at either: n-step windows
    stop there.
    """
    terminated = jnp.asarray(transition.terminated, dtype)
    truncated = jnp.asarray(transition.truncated, dtype)
    stop = terminated if bootstrap_on_truncation else jnp.maximum(terminated, truncated)
    return Transition(
        obs=jnp.asarray(transition.obs, dtype),
        action=jnp.asarray(transition.action, dtype),
        reward=jnp.asarray(transition.reward, dtype),
        next_obs=jnp.asarray(transition.next_obs, dtype),
        terminated=stop,
        episode_end=jnp.maximum(terminated, truncated),
    )


RUNS_AXIS = "runs"
"""The axis name the batched loops give ``vmap`` over their runs (``shared_over_runs``)."""


def shared_over_runs(flag: jax.Array) -> jax.Array:
    """``flag`` as one value for all runs, where the step is vmapped over ``RUNS_AXIS``
    (else ``flag`` itself).

    The runs of a batch step in lockstep with one learning schedule, so whether they can
    learn is the same for all of them. Computed per run, the flag is batched and ``vmap``
    turns the update's ``lax.cond`` into a select of both branches: every warm-up step
    then pays for an update, and XLA fuses the replay write into the batch's gather and
    copies whole buffer fields each step to keep the old values. Unbatched, the
    conditional stays.
    """
    try:
        return jax.lax.pmin(flag.astype(jnp.int32), RUNS_AXIS) > 0
    except NameError:  # not vmapped over RUNS_AXIS
        return flag


def make_train_step(agent: Agent, buffer: Buffer, noise: Noise, config: Config) -> TrainStep:
    """Builds the fused train step from its parts.

    Args:
      agent: ``make_agent(...)``; its sizes and dtype fix the buffer's items.
      buffer: ``replay.make_buffer(...)``, uniform or prioritized.
      noise: ``noise.make_noise(...)``.
      config: the run's config; the step reads ``batch_size``, ``learning_starts``,
        ``warmup_steps``, ``bootstrap_on_truncation`` and ``per_eps``.
    """
    dtype = agent.dtype
    batch_size = config.batch_size
    learning_starts = config.learning_starts
    warmup_steps = config.warmup_steps
    decay_steps, final_fraction = config.noise_decay_steps, config.noise_final_fraction
    bootstrap_on_truncation = config.bootstrap_on_truncation
    per_eps = config.per_eps
    select_learning = config.pixels
    no_slots = jnp.full((batch_size,), -1, jnp.int32)  # outside the buffer: set_priorities skips it

    def init(key: jax.Array, hyper: Hyperparams | None = None) -> TrainState:
        """A new run's state; ``hyper`` (from ``hyperparams_of``) defaults to the config's."""
        agent_key, run_key = jax.random.split(key)
        hyper = hyperparams_of(config, np.dtype(dtype)) if hyper is None else hyper
        obs, scalar = jnp.zeros((agent.obs_dim,), dtype), jnp.zeros((), dtype)
        example = Transition(obs, jnp.zeros((agent.act_dim,), dtype), scalar, obs, scalar, scalar)
        return TrainState(
            agent=agent.init(agent_key),
            buffer=buffer.init(example),
            noise=noise.init(dtype),
            key=run_key,
            env_steps=jnp.zeros((), jnp.int32),
            health=jnp.zeros((len(HEALTH_FIELDS),), jnp.int32),
            hyper=jax.tree.map(lambda x: jnp.asarray(x, dtype), hyper),
        )

    def explore(key, policy_params, obs, noise_state, env_steps, hyper):
        keys = act_keys(key)
        eps, noise_state = noise.sample(keys.noise, noise_state, hyper)
        if decay_steps:  # traced only when on: the default step is the same program
            eps = eps * linear_decay(env_steps, decay_steps, final_fraction, eps.dtype)
        policy = jnp.clip(agent.act(policy_params, obs) + eps, -1.0, 1.0)
        uniform = jax.random.uniform(keys.uniform, policy.shape, policy.dtype, -1.0, 1.0)
        return jnp.where(env_steps < warmup_steps, uniform, policy), noise_state

    def first_action(state: TrainState, obs: jax.Array):
        """The action for the first observation of the run (nothing to add or learn yet)."""
        key, act_key = first_action_keys(state.key)
        noise_state = noise.reset(state.noise)
        action, noise_state = explore(act_key, agent.policy_of(state.agent), jnp.asarray(obs, dtype),
                                      noise_state, state.env_steps, state.hyper)
        zero = jnp.zeros((), dtype)
        return state._replace(noise=noise_state, key=key), action, StepInfo(zero, zero, zero, no_slots)

    def update_branch(key, agent_state: AgentState, buffer_state, hyper):
        agent_state, info, sample, priorities = learn(agent, buffer, batch_size, per_eps, key,
                                                      agent_state, buffer_state, hyper)
        step_info = StepInfo(info.critic_loss, info.actor_loss, info.q_mean, sample.indices)
        return agent_state, step_info, priorities

    def skip(key, agent_state: AgentState, buffer_state, hyper):
        zero = jnp.zeros((), dtype)
        return agent_state, StepInfo(zero, zero, zero, no_slots), jnp.zeros((batch_size,), dtype)

    def learn_or_skip(can_learn, key, agent_state: AgentState, buffer_state, hyper):
        if not select_learning:
            can_learn = shared_over_runs(can_learn)
            return jax.lax.cond(can_learn, update_branch, skip, key, agent_state, buffer_state, hyper)
        # XLA's CPU backend runs the convolutions of a pixel encoder several times slower
        # inside a conditional than outside one, so with pixels the
        # update always runs and its result is kept once the buffer is ready.
        learned = update_branch(key, agent_state, buffer_state, hyper)
        skipped = skip(key, agent_state, buffer_state, hyper)
        return jax.tree.map(lambda a, b: jnp.where(can_learn, a, b), learned, skipped)

    def step(state: TrainState, transition: EnvTransition, policy_obs: jax.Array):
        """Adds one transition, learns from a batch, and picks the next action.

        Args:
          state: the run's state (donate it).
          transition: the environment step just taken.
          policy_obs: ``[obs_dim]``, what the next action is for: ``next_obs``, or the
            reset observation after an episode end.

        Returns:
          ``(new_state, action: [act_dim] in [-1, 1], StepInfo)``.
        """
        item = stored(transition, dtype, bootstrap_on_truncation)
        buffer_state = buffer.add(state.buffer, item, state.hyper)
        env_steps = state.env_steps + 1
        keys = step_keys(state.key)
        agent_state, info, priorities = learn_or_skip(
            buffer.can_sample(buffer_state, learning_starts), keys.learn, state.agent, buffer_state,
            state.hyper)
        if buffer.set_priorities is not None:
            # Outside the cond, so that XLA updates the sum tree in place rather than
            # copying it into both branches.
            buffer_state = buffer.set_priorities(buffer_state, info.indices, priorities, state.hyper)
        episode_start = item.episode_end > 0
        noise_state = jnp.where(episode_start, noise.reset(state.noise), state.noise)
        action, noise_state = explore(keys.act, agent.policy_of(agent_state),
                                      jnp.asarray(policy_obs, dtype), noise_state, env_steps, state.hyper)
        # One small vector op, so the watch adds a single fusion to the step.
        finite = jnp.stack([jnp.isfinite(info.critic_loss), jnp.isfinite(info.actor_loss),
                            jnp.isfinite(info.q_mean), jnp.all(jnp.isfinite(action))])
        health = jnp.where((state.health == 0) & ~finite, env_steps, state.health)
        new_state = TrainState(agent_state, buffer_state, noise_state, keys.carry, env_steps, health,
                               state.hyper)
        return new_state, action, info

    def load_demos(state: TrainState, demos: EnvTransition) -> TrainState:
        items = jax.vmap(lambda t: stored(t, dtype, bootstrap_on_truncation))(demos)
        return state._replace(buffer=buffer.load_demos(state.buffer, items, state.hyper))

    return TrainStep(init, first_action, step, agent, buffer, noise,
                     load_demos if buffer.demo_size else None)


def train_step_for(config: Config, obs_dim: int, act_dim: int, dtype=jnp.float32,
                   demo_size: int = 0, matmul_convs: bool = False) -> TrainStep:
    """The train step the config describes: ``make_agent``, ``make_buffer`` and
    ``make_noise`` of ``config``, for one environment's sizes.

    Args:
      config: the run's config.
      obs_dim: size of a flat observation.
      act_dim: size of a flat action.
      dtype: float dtype of parameters, buffer and noise (float64 needs ``jax_enable_x64``).
      demo_size: the buffer's slots kept for demonstrations (``TrainStep.load_demos``).
      matmul_convs: a pixel encoder's convolutions as matmuls (``agent.make_agent``).
    """
    agent = make_agent(config, obs_dim, act_dim, dtype, matmul_convs)
    return make_train_step(agent, make_buffer(config, dtype, demo_size), make_noise(config, act_dim),
                           config)


def jit_train_step(ts: TrainStep) -> Callable[..., tuple[TrainState, jax.Array, StepInfo]]:
    """``ts.step`` jitted as the host loop runs it: one compile per run, the state donated
    (so the buffer is updated in place, not copied). Call it with the same argument types
    every step (``host_transition``), and nothing recompiles after the first call."""
    return jax.jit(ts.step, donate_argnums=0)


def host_transition(obs, action, reward, next_obs, terminated, truncated,
                    dtype=np.float32) -> EnvTransition:
    """An environment step on the host as the ``EnvTransition`` the step takes: numpy
    arrays of the run's dtype, so every call has the same argument types (one compile)."""
    as_dtype = np.dtype(dtype).type
    return EnvTransition(np.asarray(obs, dtype), np.asarray(action, dtype), as_dtype(reward),
                         np.asarray(next_obs, dtype), as_dtype(terminated), as_dtype(truncated))
