"""The fused train step: one jitted call per environment step.

``step(state, packed) -> (state, next_action, losses)`` adds the transition the
environment just produced, samples a batch, updates the agent (once the buffer holds
``learning_starts`` items), and returns the next exploratory action. Both the host loop
and an on-device loop drive this same function; neither re-implements the algorithm.

To keep the per-step host overhead small, the step takes one flat float32 vector
(see ``pack``) instead of a pytree of small arrays, and the caller donates ``state``
so that the replay buffer is updated in place rather than copied.

The buffer is ``replay.make_buffer(config)``: uniform or prioritized, with n-step
returns assembled at sample time. The batch's reward, bootstrap ``discount`` and next
observation come from the buffer's n-step transitions, the critic loss is weighted by
the sample's importance weights (ones for uniform), and after each update the sampled
slots get priorities ``|δ| + per_eps`` (a no-op for uniform).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.agent import Agent, AgentState, Batch, make_agent
from ddpg_jax.config import Config
from ddpg_jax.noise import Noise, make_noise
from ddpg_jax.replay.buffer import make_buffer
from ddpg_jax.replay.ring import Transition
from ddpg_jax.replay.uniform import Buffer

# What the step watches for non-finite values, in the order of ``TrainState.health``.
HEALTH_FIELDS = ("critic_loss", "actor_loss", "q_mean", "action")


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


class Losses(NamedTuple):
    """The last update's scalars (zeros before updates start)."""

    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array


class Draws(NamedTuple):
    """The random numbers one step used; returned only by a step built with
    ``record_draws=True`` (the torch reference replays them in the training-run parity).

    ``indices: [B]`` int32, the sampled buffer slots (-1 where no update ran);
    ``normal: [act_dim]``, the standard normal behind the exploration noise;
    ``uniform: [act_dim]``, the warm-up action in [-1, 1)."""

    indices: jax.Array
    normal: jax.Array
    uniform: jax.Array


class TrainStep(NamedTuple):
    """``init(key) -> TrainState``; ``first_action(state, obs) -> (state, action)``;
    ``step(state, packed) -> (state, action, Losses)``; ``pack(...)`` builds ``packed``;
    ``learn(key, agent_state, buffer_state)`` is the update inside ``step``. With
    ``record_draws=True``, ``first_action`` and ``step`` also return the step's ``Draws``.

    None of them is jitted: the caller jits (``donate_argnums=0``)."""

    init: Any
    first_action: Any
    step: Any
    pack: Any
    learn: Any
    agent: Agent
    buffer: Buffer
    noise: Noise


def make_train_step(
    config: Config, obs_dim: int, act_dim: int, dtype=jnp.float32, *, record_draws: bool = False
) -> TrainStep:
    """Builds the fused DDPG train step for one environment's sizes.

    Args:
      config: the run's config.
      obs_dim: size of a flat observation.
      act_dim: size of a flat action.
      dtype: float dtype of parameters, buffer and noise.
      record_draws: also return each step's ``Draws`` (for the torch parity run; the
        default step traces none of it).
    """
    agent = make_agent(config, obs_dim, act_dim, dtype)
    buffer = make_buffer(config, dtype)
    noise = make_noise(config, act_dim)
    per_eps = config.per_eps
    batch_size = config.batch_size
    learning_starts = config.learning_starts
    warmup_steps = config.warmup_steps
    bootstrap_on_truncation = config.bootstrap_on_truncation

    # Layout of the packed per-step input vector.
    o, a = obs_dim, act_dim
    sl_obs = slice(0, o)
    sl_action = slice(o, o + a)
    i_reward = o + a
    sl_next = slice(o + a + 1, 2 * o + a + 1)
    i_term = 2 * o + a + 1
    i_trunc = i_term + 1
    sl_policy = slice(i_trunc + 1, i_trunc + 1 + o)
    packed_size = i_trunc + 1 + o

    def init(key: jax.Array) -> TrainState:
        agent_key, run_key = jax.random.split(key)
        example = Transition(
            obs=jnp.zeros((obs_dim,), dtype),
            action=jnp.zeros((act_dim,), dtype),
            reward=jnp.zeros((), dtype),
            next_obs=jnp.zeros((obs_dim,), dtype),
            terminated=jnp.zeros((), dtype),
            episode_end=jnp.zeros((), dtype),
        )
        return TrainState(
            agent=agent.init(agent_key),
            buffer=buffer.init(example),
            noise=noise.init(dtype),
            key=run_key,
            env_steps=jnp.zeros((), jnp.int32),
            health=jnp.zeros((len(HEALTH_FIELDS),), jnp.int32),
        )

    def pack(obs, action, reward, next_obs, terminated, truncated, policy_obs) -> np.ndarray:
        """Host side: one flat vector for ``step``. ``policy_obs`` is the observation the
        next action is for (``next_obs``, or the reset observation after an episode end)."""
        out = np.empty((packed_size,), np.dtype(dtype))
        out[sl_obs] = obs
        out[sl_action] = action
        out[i_reward] = reward
        out[sl_next] = next_obs
        out[i_term] = terminated
        out[i_trunc] = truncated
        out[sl_policy] = policy_obs
        return out

    def explore(key, actor_params, obs, noise_state, env_steps):
        noise_key, random_key = jax.random.split(key)
        eps, noise_state = noise.sample(noise_key, noise_state)
        policy = jnp.clip(agent.act(actor_params, obs) + eps, -1.0, 1.0)
        uniform = jax.random.uniform(random_key, policy.shape, policy.dtype, -1.0, 1.0)
        action = jnp.where(env_steps < warmup_steps, uniform, policy)
        if record_draws:
            # noise.sample's standard normal, drawn again from the same key.
            normal = jax.random.normal(noise_key, eps.shape, eps.dtype)
            return action, noise_state, (normal, uniform)
        return action, noise_state, None

    def first_action(state: TrainState, obs: jax.Array):
        """The action for the first observation of the run (nothing to add or learn yet)."""
        key, act_key = jax.random.split(state.key)
        noise_state = noise.reset(state.noise)
        action, noise_state, drawn = explore(
            act_key, state.agent.actor_params, jnp.asarray(obs, dtype), noise_state, state.env_steps
        )
        state = state._replace(noise=noise_state, key=key)
        if record_draws:
            return state, action, Draws(jnp.full((batch_size,), -1, jnp.int32), *drawn)
        return state, action

    def learn(key, agent_state: AgentState, buffer_state):
        """One update on a batch the buffer samples with ``key``.

        Returns:
          ``(agent_state, UpdateInfo, BufferSample, priorities [B])``: the new priorities
          ``|δ| + per_eps`` of the sampled slots, for ``buffer.set_priorities`` (the
          step sets them; the parity checks call this directly).
        """
        # step = updates done so far: it drives the prioritized buffer's β schedule.
        sample = buffer.sample(key, buffer_state, batch_size, agent_state.step)
        exp = sample.experience
        batch = Batch(
            obs=exp.obs,
            action=exp.action,
            reward=exp.reward,
            next_obs=exp.next_obs,
            discount=exp.discount,
        )
        agent_state, info = agent.update(agent_state, batch, sample.weights)
        return agent_state, info, sample, jnp.abs(info.td_error) + per_eps

    def update_branch(key, agent_state: AgentState, buffer_state):
        agent_state, info, sample, priorities = learn(key, agent_state, buffer_state)
        losses = Losses(info.critic_loss, info.actor_loss, info.q_mean)
        return agent_state, losses, sample.indices, priorities

    def skip(key, agent_state: AgentState, buffer_state):
        zero = jnp.zeros((), dtype)
        # Index -1 is outside the buffer: set_priorities skips it.
        no_slots = jnp.full((batch_size,), -1, jnp.int32)
        return agent_state, Losses(zero, zero, zero), no_slots, jnp.zeros((batch_size,), dtype)

    def step(state: TrainState, packed: jax.Array):
        """Adds one transition, learns from a batch, and picks the next action.

        Args:
          state: the run's state (donate it).
          packed: ``[2 * obs_dim + act_dim + 3 + obs_dim]`` from ``pack``.

        Returns:
          ``(new_state, action: [act_dim] in [-1, 1], Losses)``.
        """
        packed = packed.astype(dtype)
        terminated = packed[i_term]
        truncated = packed[i_trunc]
        # Truncation is a time limit, not an end of the task: bootstrap through it
        # unless the config asks for the tutorial's done = terminated or truncated.
        stop = terminated if bootstrap_on_truncation else jnp.maximum(terminated, truncated)
        transition = Transition(
            obs=packed[sl_obs],
            action=packed[sl_action],
            reward=packed[i_reward],
            next_obs=packed[sl_next],
            terminated=stop,
            episode_end=jnp.maximum(terminated, truncated),  # n-step windows stop here
        )
        buffer_state = buffer.add(state.buffer, transition)
        env_steps = state.env_steps + 1
        key, learn_key, act_key = jax.random.split(state.key, 3)

        agent_state, losses, slots, priorities = jax.lax.cond(
            buffer.can_sample(buffer_state, learning_starts),
            update_branch,
            skip,
            learn_key,
            state.agent,
            buffer_state,
        )
        # Outside the cond, so that XLA updates the sum tree in place rather than copying
        # it into both branches.
        buffer_state = buffer.set_priorities(buffer_state, slots, priorities)

        episode_start = jnp.maximum(terminated, truncated) > 0
        noise_state = jnp.where(episode_start, noise.reset(state.noise), state.noise)
        action, noise_state, drawn = explore(
            act_key, agent_state.actor_params, packed[sl_policy], noise_state, env_steps
        )
        # One small vector op, so the watch adds a single fusion to the step.
        finite = jnp.stack([jnp.isfinite(losses.critic_loss), jnp.isfinite(losses.actor_loss),
                            jnp.isfinite(losses.q_mean), jnp.all(jnp.isfinite(action))])
        health = jnp.where((state.health == 0) & ~finite, env_steps, state.health)
        new_state = TrainState(agent_state, buffer_state, noise_state, key, env_steps, health)
        if record_draws:
            # The slots learn sampled (-1 where no update ran), as the cond returned them.
            return new_state, action, losses, Draws(slots, *drawn)
        return new_state, action, losses

    return TrainStep(init, first_action, step, pack, learn, agent, buffer, noise)
