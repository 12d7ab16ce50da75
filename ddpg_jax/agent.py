"""DDPG (Lillicrap et al., 2015, arXiv:1509.02971) as pure functions over a state pytree.

``make_agent`` returns ``Agent(init, act, update)``. ``update`` does what the tutorial's
``DDPG.update`` does, in the same order: one Adam step on the critic's MSE to the
bootstrapped target, one Adam step on the actor's ``-mean Q(s, μ(s))`` through the
*updated* critic, then Polyak updates of both targets with τ.

The batch carries the bootstrap multiplier ``discount`` (``γ(1 - terminated)`` for a
one-step transition, ``γ^m(1 - terminated)`` for an m-step one), so the update does not
care how the transition was assembled.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from ddpg_jax.config import Config
from ddpg_jax.hyperparams import Hyperparams, hyperparams_of
from ddpg_jax.networks import Networks, make_networks
from ddpg_jax.optim import adam
from ddpg_jax.replay.base import Batch


class AgentState(NamedTuple):
    """Everything the update changes."""

    actor_params: Any
    critic_params: Any
    actor_target: Any
    critic_target: Any
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # int32 [], number of updates done


class UpdateInfo(NamedTuple):
    """What an update reports: the scalar losses and mean Q, the TD targets
    ``td_target: [B]`` = ``y = r + discount · Q'(s', μ'(s'))`` under the target networks,
    and ``td_error: [B]`` = ``y - Q(s, a)`` before the critic step (a prioritized buffer
    turns it into new priorities)."""

    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array
    td_target: jax.Array
    td_error: jax.Array


class Agent(NamedTuple):
    """``init(key) -> AgentState``; ``act(actor_params, obs) -> action in [-1, 1]``;
    ``update(key, state, batch, weights) -> (state, UpdateInfo)``. The sizes and dtype
    are static fields (the train step builds its buffer's example item from them)."""

    init: Callable[[jax.Array], AgentState]
    act: Callable[[Any, jax.Array], jax.Array]
    update: Callable[..., tuple[AgentState, UpdateInfo]]
    networks: Networks
    obs_dim: int
    act_dim: int
    dtype: Any


def polyak(new: Any, old: Any, hyper: Hyperparams) -> Any:
    """The soft target update ``τ · new + (1 - τ) · old`` (as ``optax.incremental_update``,
    with ``1 - τ`` from the host)."""
    return jax.tree.map(lambda n, o: hyper.tau * n + hyper.tau_complement * o, new, old)


def make_agent(config: Config, obs_dim: int, act_dim: int, dtype=jnp.float32) -> Agent:
    """Builds the DDPG functions for one observation and action size.

    Args:
      config: the run's config (γ is not used here: it is folded into ``Batch.discount``).
      obs_dim: size of a flat observation.
      act_dim: size of a flat action.
      dtype: parameter dtype (float64 needs ``jax_enable_x64``, for parity checks).
    """
    nets = make_networks(obs_dim, act_dim, config.hidden_sizes)
    defaults = hyperparams_of(config, dtype)
    # optax.adam, with bias corrections that stay accurate in float32 (see optim.py). The
    # learning rate only scales the update: its state is the same for every rate.
    init_optim = adam(config.actor_lr).init

    def init(key: jax.Array) -> AgentState:
        actor_key, critic_key = jax.random.split(key)
        actor_params = nets.actor_init(actor_key, dtype)
        critic_params = nets.critic_init(critic_key, dtype)
        return AgentState(
            actor_params=actor_params,
            critic_params=critic_params,
            # The tutorial's copy.deepcopy: targets start equal to the online networks.
            actor_target=jax.tree.map(jnp.copy, actor_params),
            critic_target=jax.tree.map(jnp.copy, critic_params),
            actor_opt=init_optim(actor_params),
            critic_opt=init_optim(critic_params),
            step=jnp.zeros((), jnp.int32),
        )

    def act(actor_params, obs: jax.Array) -> jax.Array:
        return nets.actor(actor_params, obs)

    def critic_loss_fn(critic_params, batch: Batch, target: jax.Array, weights: jax.Array):
        q = nets.critic(critic_params, batch.obs, batch.action)
        td_error = target - q
        loss = jnp.mean(weights * jnp.square(td_error))
        return loss, (q, td_error)

    def actor_loss_fn(actor_params, critic_params, obs: jax.Array):
        return -jnp.mean(nets.critic(critic_params, obs, nets.actor(actor_params, obs)))

    def update(key: jax.Array, state: AgentState, batch: Batch, weights: jax.Array | None = None,
               hyper: Hyperparams | None = None):
        """One DDPG update.

        Args:
          key: randomness of the update. DDPG draws none; the key is there so that a
            variant that does (target policy smoothing, dropout) keeps the signature.
          state: the agent's state.
          batch: a ``Batch`` of B transitions.
          weights: ``[B]`` importance weights of the critic's squared errors (None: ones).
          hyper: the learning rates and τ as arrays (None: the config's values).

        Returns:
          ``(new_state, UpdateInfo)``.
        """
        del key
        hyper = defaults if hyper is None else hyper
        if weights is None:
            weights = jnp.ones_like(batch.reward)
        next_action = nets.actor(state.actor_target, batch.next_obs)
        next_q = nets.critic(state.critic_target, batch.next_obs, next_action)
        target = jax.lax.stop_gradient(batch.reward + batch.discount * next_q)

        (critic_loss, (q, td_error)), critic_grads = jax.value_and_grad(
            critic_loss_fn, has_aux=True
        )(state.critic_params, batch, target, weights)
        critic_updates, critic_opt = adam(hyper.critic_lr).update(critic_grads, state.critic_opt)
        critic_params = optax.apply_updates(state.critic_params, critic_updates)

        actor_loss, actor_grads = jax.value_and_grad(actor_loss_fn)(
            state.actor_params, critic_params, batch.obs
        )
        actor_updates, actor_opt = adam(hyper.actor_lr).update(actor_grads, state.actor_opt)
        actor_params = optax.apply_updates(state.actor_params, actor_updates)

        new_state = AgentState(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_target=polyak(actor_params, state.actor_target, hyper),
            critic_target=polyak(critic_params, state.critic_target, hyper),
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            step=state.step + 1,
        )
        info = UpdateInfo(critic_loss, actor_loss, jnp.mean(q), target, td_error)
        return new_state, info

    return Agent(init, act, update, nets, obs_dim, act_dim, dtype)
