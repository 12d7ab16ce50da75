"""DDPG (Lillicrap et al., 2015, arXiv:1509.02971) as pure functions over a state pytree.

``make_agent`` returns ``Agent(init, act, update)``. ``update`` does what the tutorial's
``DDPG.update`` does, in the same order: one Adam step on the critic's MSE to the
bootstrapped target, one Adam step on the actor's ``-mean Q(s, μ(s))`` through the
*updated* critic, then Polyak updates of both targets with τ.

The batch carries the bootstrap multiplier ``discount`` (``γ(1 - terminated)`` for a
one-step transition, ``γ^m(1 - terminated)`` for an m-step one), so the update does not
care how the transition was assembled.

Switches of the config, all off by default, change the update where they are on
(decided at trace time, so the default traces the plain DDPG ops): TD3's three changes
(Fujimoto et al. 2018, arXiv:1802.09477) are ``twin_critics`` (two critics, each
regressed on ``y = r + discount · min(Q1', Q2')``, the actor following critic 1; they are
one stacked ensemble, ``networks.Ensemble``, their parameters on a leading axis and their
passes vmapped over it, as rejax's),
``target_policy_noise`` (``μ'(s')`` smoothed by clipped Gaussian noise) and
``policy_delay`` (the actor's step and the soft target updates on every d-th update
only); ``critic_dropout`` and ``critic_layer_norm`` change the critic (networks.py),
``weight_decay`` and ``grad_clip_norm`` the optimizer (optim.py), and
``actor_preact_penalty`` adds ``w · mean(z²)`` of the actor's pre-tanh output ``z`` to
its loss (keeping the tanh out of saturation). ``batch_norm`` adds
Lillicrap et al.'s batch norms: every pass of an update normalises with the batch's
statistics, the critic's and actor's steps keep the running ones they produce
(``AgentState.batch_stats``; the targets' follow by Polyak averaging), and acting and
the targets use the running ones: ``act(policy_of(state), obs)``. ``pixels`` puts a CNN
encoder in front of both networks (networks.Encoder): it lives in the critic's
parameters and learns from the critic's loss; the actor reads its features (the
target actor the target critic 1's), and a second critic has an encoder of its own.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax

from ddpg_jax.cloning import bc_loss, cloning_inputs
from ddpg_jax.config import Config
from ddpg_jax.hyperparams import Hyperparams, hyperparams_of
from ddpg_jax.networks import Encoder, Ensemble, Networks, make_networks
from ddpg_jax.optim import optimizer as make_optimizer
from ddpg_jax.pixel_format import FRAMES, SIZE
from ddpg_jax.random_shift import random_shift
from ddpg_jax.replay.base import Batch
from ddpg_jax.schedules import linear_decay


class BatchStats(NamedTuple):
    """The running batch-norm statistics of each network (``{"bnK": {"mean", "var"}}``;
    the critics' stacked as their parameters are); the targets' follow the online ones by
    Polyak averaging, as their parameters do."""

    actor: Any
    critic: Any
    actor_target: Any
    critic_target: Any


class AgentState(NamedTuple):
    """Everything the update changes. The ``critic_*`` parts are the critic ensemble's
    (``networks.Ensemble``): with ``twin_critics`` every leaf has a leading ``[2]`` axis
    (critic 1 at index 0), with one critic they are its own. ``batch_stats`` exists with
    ``batch_norm`` only (None, an empty pytree, otherwise: the plain state's leaves and
    key paths are unchanged)."""

    actor_params: Any
    critic_params: Any
    actor_target: Any
    critic_target: Any
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    step: jax.Array  # int32 [], number of updates done
    batch_stats: BatchStats | None = None


class Policy(NamedTuple):
    """What acting needs with batch norms or pixels: the actor's parameters, its running
    statistics and the pixel encoder's parameters (None where the switch is off)."""

    params: Any
    stats: Any = None
    encoder: Any = None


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


class UpdateKeys(NamedTuple):
    """The subkeys of one update (drawn from only where a switch uses them):
    ``target_noise`` smooths the target action; ``critics`` (critic 1's, critic 2's) and
    ``actor`` key the critic's dropout in each loss."""

    target_noise: jax.Array
    critics: tuple[jax.Array, jax.Array]
    actor: jax.Array


def update_keys(key: jax.Array) -> UpdateKeys:
    """Splits an update's key into its named subkeys."""
    keys = jax.random.split(key, 4)
    return UpdateKeys(keys[0], (keys[1], keys[2]), keys[3])


def target_noise_normal(key: jax.Array, shape: tuple[int, ...], dtype) -> jax.Array:
    """The standard normal ``[B, act_dim]`` under an update's target policy smoothing, as
    ``update(key, ...)`` draws it (the parity check hands it to the torch reference)."""
    return jax.random.normal(update_keys(key).target_noise, shape, dtype)


def smoothed(action: jax.Array, normal: jax.Array, sigma: float, noise_clip: float) -> jax.Array:
    """TD3's target policy smoothing: ``clip(a + clip(σ·ε, -c, c), -1, 1)``, in the actor's
    [-1, 1] action space (Fujimoto et al. 2018, eq. 14)."""
    return jnp.clip(action + jnp.clip(sigma * normal, -noise_clip, noise_clip), -1.0, 1.0)


class Agent(NamedTuple):
    """``init(key) -> AgentState``; ``act(policy, obs) -> action in [-1, 1]``, where
    ``policy = policy_of(state)`` (the actor's parameters, or a ``Policy`` with its batch
    norms' running statistics); ``update(key, state, batch, weights) -> (state,
    UpdateInfo)``. The sizes and dtype are static fields (the train step builds its
    buffer's example item from them), as is ``critics``, the critics' ensemble
    (``critics.member(state.critic_params, 0)`` is critic 1's parameters)."""

    init: Callable[[jax.Array], AgentState]
    act: Callable[[Any, jax.Array], jax.Array]
    update: Callable[..., tuple[AgentState, UpdateInfo]]
    networks: Networks
    obs_dim: int
    act_dim: int
    dtype: Any
    policy_of: Callable[[AgentState], Any]
    critics: Ensemble


def polyak(new: Any, old: Any, hyper: Hyperparams) -> Any:
    """The soft target update ``τ · new + (1 - τ) · old`` (as ``optax.incremental_update``,
    with ``1 - τ`` from the host)."""
    return jax.tree.map(lambda n, o: hyper.tau * n + hyper.tau_complement * o, new, old)


def _copy(tree: Any) -> Any:
    # Separate buffers: a donated state must not hold one buffer twice.
    return jax.tree.map(jnp.copy, tree)


# DrQ's shift draws from fold_in(update key, SHIFT_KEY_STREAM), so turning it on leaves
# every other draw of the update as it was.
SHIFT_KEY_STREAM = 7


def make_agent(config: Config, obs_dim: int, act_dim: int, dtype=jnp.float32,
               matmul_convs: bool = False) -> Agent:
    """Builds the DDPG functions for one observation and action size.

    The stabilising switches of ``config`` (critic dropout and layer norm, batch norm,
    weight decay, gradient clipping, TD3's twin critics, target smoothing and policy
    delay) and ``pixels`` are read here, at trace time: with all of them off the update
    traces the plain DDPG ops.

    Args:
      config: the run's config (γ is not used here: it is folded into ``Batch.discount``).
      obs_dim: size of a flat observation.
      act_dim: size of a flat action.
      dtype: parameter dtype (float64 needs ``jax_enable_x64``, for parity checks).
      matmul_convs: a pixel encoder's convolutions as matmuls (``networks.MatmulConv``),
        for a step that runs inside ``lax.scan`` on a CPU.
    """
    nets = make_networks(obs_dim, act_dim, config.hidden_sizes,
                         critic_layer_norm=config.critic_layer_norm,
                         critic_dropout=config.critic_dropout, batch_norm=config.batch_norm,
                         encoder=Encoder(SIZE, FRAMES, matmul_convs=matmul_convs) if config.pixels else None)
    defaults = hyperparams_of(config, dtype)
    critics = Ensemble(config.num_critics)
    delay, batch_norm, pixels = config.policy_delay, config.batch_norm, config.pixels
    sigma, noise_clip = config.target_policy_noise, config.target_noise_clip
    lr_decay, lr_final = config.lr_decay_steps, config.lr_final_fraction
    draws = bool(sigma or config.critic_dropout)  # the update splits its key only then
    bc_weight, bc_steps = config.bc_weight, config.bc_steps
    shift = config.pixel_shift
    preact_penalty = config.actor_preact_penalty

    def optimizer(learning_rate) -> optax.GradientTransformation:
        # Adam with bias corrections that stay accurate in float32 (see optim.py). The
        # learning rate only scales the update: its state is the same for every rate.
        return make_optimizer(learning_rate, config.weight_decay, config.grad_clip_norm)

    def init_critic(key: jax.Array) -> tuple[Any, Any, optax.OptState]:
        params = nets.critic_init(key, dtype)
        # The tutorial's copy.deepcopy: targets start equal to the online networks.
        return params, _copy(params), optimizer(config.critic_lr).init(params)

    def init_stats() -> BatchStats:
        actor_stats, critic_stats = nets.stats_init(dtype)
        critic_stats = critics.stack([_copy(critic_stats) for _ in range(critics.size)])
        return BatchStats(actor_stats, critic_stats, _copy(actor_stats), _copy(critic_stats))

    def init(key: jax.Array) -> AgentState:
        actor_key, critic_key = jax.random.split(key)
        actor_params = nets.actor_init(actor_key, dtype)
        # Critic 1 from the split, critic k > 1 from fold_in(key, k).
        critic_keys = [critic_key] + [jax.random.fold_in(key, k) for k in range(2, critics.size + 1)]
        critic_params, critic_target, critic_opt = critics.map(init_critic)(critics.stack(critic_keys))
        state = AgentState(
            actor_params=actor_params,
            critic_params=critic_params,
            actor_target=_copy(actor_params),
            critic_target=critic_target,
            actor_opt=optimizer(config.actor_lr).init(actor_params),
            critic_opt=critic_opt,
            step=jnp.zeros((), jnp.int32),
        )
        if batch_norm:
            state = state._replace(batch_stats=init_stats())
        return state

    def stats(state: AgentState, name: str) -> Any:
        """A network's running statistics (None without batch norms)."""
        return None if state.batch_stats is None else getattr(state.batch_stats, name)

    def with_stats(state: AgentState, **new) -> AgentState:
        """``state`` with some networks' running statistics replaced (as is without batch norms)."""
        return state._replace(batch_stats=state.batch_stats._replace(**new)) if batch_norm else state

    def encode(critic_params, obs: jax.Array) -> jax.Array:
        """What the networks see of ``obs``: with pixels, the features of the encoder in
        ``critic_params`` (trained by that critic's loss only); else ``obs`` itself."""
        return nets.encode(critic_params["encoder"], obs) if pixels else obs

    def policy_of(state: AgentState) -> Any:
        if not (batch_norm or pixels):
            return state.actor_params
        return Policy(state.actor_params, stats(state, "actor"),
                      critics.member(state.critic_params, 0)["encoder"] if pixels else None)

    def act(policy, obs: jax.Array) -> jax.Array:
        if not (batch_norm or pixels):
            return nets.actor(policy, obs)
        x = nets.encode(policy.encoder, obs) if pixels else obs
        return nets.actor(policy.params, x, policy.stats)

    def critic_loss_fn(critic_params, batch: Batch, target: jax.Array, weights: jax.Array,
                       dropout_key, critic_stats):
        q, critic_stats = nets.critic_batch(critic_params, encode(critic_params, batch.obs),
                                            batch.action, critic_stats, dropout_key)
        td_error = target - q
        loss = jnp.mean(weights * jnp.square(td_error))
        return loss, (q, td_error, critic_stats)

    def actor_loss_fn(actor_params, critic_params, obs: jax.Array, dropout_key, actor_stats,
                      critic_stats, bc=None):
        # Both networks in batch statistics, as in the updates; the critic's are not kept.
        # Differentiated in actor_params only: the encoder does not learn from the actor.
        x = encode(critic_params, obs)
        if not preact_penalty:  # the plain loss traces the plain DDPG ops
            action, actor_stats = nets.actor_batch(actor_params, x, actor_stats)
            q, _ = nets.critic_batch(critic_params, x, action, critic_stats, dropout_key)
            loss = -jnp.mean(q)
        else:
            preact, actor_stats = nets.actor_preact_batch(actor_params, x, actor_stats)
            action = jnp.tanh(preact)
            q, _ = nets.critic_batch(critic_params, x, action, critic_stats, dropout_key)
            loss = -jnp.mean(q) + preact_penalty * jnp.mean(jnp.square(preact))
        if bc is not None:
            loss = loss + bc.weight * bc_loss(action, bc)
        return loss, actor_stats

    def td_target(state: AgentState, batch: Batch, keys: UpdateKeys) -> jax.Array:
        """``y = r + discount · Q'(s', μ'(s'))``; TD3's switches smooth ``μ'(s')`` and take
        the smallest of the target critics."""
        next_x = encode(critics.member(state.critic_target, 0), batch.next_obs)
        next_action = nets.actor(state.actor_target, next_x, stats(state, "actor_target"))
        if sigma:
            normal = jax.random.normal(keys.target_noise, next_action.shape, next_action.dtype)
            next_action = smoothed(next_action, normal, sigma, noise_clip)

        def target_q(critic_target, critic_stats):
            x = encode(critic_target, batch.next_obs) if pixels else next_x
            return nets.critic(critic_target, x, next_action, stats=critic_stats)

        next_q = critics.min(critics.map(target_q)(state.critic_target, stats(state, "critic_target")))
        return jax.lax.stop_gradient(batch.reward + batch.discount * next_q)

    def critic_step(params, opt_state, batch, target, weights, lr, dropout_key, critic_stats):
        """One optimizer step of a critic: ``(params, opt_state, loss, q, td_error, stats)``."""
        (loss, (q, td_error, critic_stats)), grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(
            params, batch, target, weights, dropout_key, critic_stats)
        updates, opt_state = optimizer(lr).update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss, q, td_error, critic_stats

    def critic_1(state: AgentState) -> tuple[Any, Any]:
        """Critic 1's parameters and running statistics: the critic the actor follows."""
        return critics.member((state.critic_params, stats(state, "critic")), 0)

    def policy_step(state: AgentState, obs: jax.Array, hyper: Hyperparams, dropout_key, bc=None):
        """The actor's step through the updated critic 1, then the soft target updates."""
        critic_params, critic_stats = critic_1(state)
        (actor_loss, actor_stats), actor_grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(
            state.actor_params, critic_params, obs, dropout_key, stats(state, "actor"), critic_stats,
            bc)
        actor_updates, actor_opt = optimizer(hyper.actor_lr).update(
            actor_grads, state.actor_opt, state.actor_params)
        actor_params = optax.apply_updates(state.actor_params, actor_updates)
        state = state._replace(
            actor_params=actor_params,
            actor_target=polyak(actor_params, state.actor_target, hyper),
            critic_target=polyak(state.critic_params, state.critic_target, hyper),
            actor_opt=actor_opt,
        )
        if batch_norm:
            state = with_target_stats(state, actor_stats, hyper)
        return state, actor_loss

    def with_target_stats(state: AgentState, actor_stats, hyper: Hyperparams) -> AgentState:
        """The actor's new running statistics, and every target's Polyak step toward its
        online network's."""
        old = state.batch_stats
        state = with_stats(state, actor=actor_stats,
                           actor_target=polyak(actor_stats, old.actor_target, hyper),
                           critic_target=polyak(old.critic, old.critic_target, hyper))
        return state

    def policy_hold(state: AgentState, obs: jax.Array, hyper: Hyperparams, dropout_key, bc=None):
        """A delayed update's turn without the actor's step: the actor's loss only."""
        critic_params, critic_stats = critic_1(state)
        actor_loss, _ = actor_loss_fn(state.actor_params, critic_params, obs, dropout_key,
                                      stats(state, "actor"), critic_stats, bc)
        return state, actor_loss

    def update(key: jax.Array, state: AgentState, batch: Batch, weights: jax.Array | None = None,
               hyper: Hyperparams | None = None, demo_mask: jax.Array | None = None):
        """One DDPG update (with TD3's changes where the config turns them on).

        Args:
          key: randomness of the update: target policy smoothing and critic dropout
            draw from it (``update_keys``); plain DDPG draws none.
          state: the agent's state.
          batch: a ``Batch`` of B transitions.
          weights: ``[B]`` importance weights of the critic's squared errors (None: ones).
          hyper: the learning rates and τ as arrays (None: the config's values).
          demo_mask: ``[B]`` bool, the batch's demonstration items (None: none); read only
            with ``bc_weight`` > 0, for the behaviour-cloning term (``bc_loss``).

        Returns:
          ``(new_state, UpdateInfo)``; with twin critics ``critic_loss`` is the mean of
          both critics' losses, and ``q_mean``, ``td_error`` are critic 1's. Under a policy
          delay, ``actor_loss`` is the actor's loss on the batch in every update, stepped
          or not; with ``actor_preact_penalty`` it includes the penalty.
        """
        if shift:  # DrQ: obs and next_obs shifted independently; the other keys stay as they were
            obs_key, next_key = jax.random.split(jax.random.fold_in(key, SHIFT_KEY_STREAM))
            batch = batch._replace(obs=random_shift(obs_key, batch.obs, shift),
                                   next_obs=random_shift(next_key, batch.next_obs, shift))
        keys = update_keys(key) if draws else UpdateKeys(None, (None, None), None)
        hyper = defaults if hyper is None else hyper
        if lr_decay:  # traced only when on: the default update is the same program
            factor = linear_decay(state.step, lr_decay, lr_final, dtype)
            hyper = hyper._replace(actor_lr=hyper.actor_lr * factor, critic_lr=hyper.critic_lr * factor)
        if weights is None:
            weights = jnp.ones_like(batch.reward)
        # None with bc_weight 0: the plain update's program.
        bc = cloning_inputs(batch.action, demo_mask, state.step, bc_weight, bc_steps, dtype)
        target = td_target(state, batch, keys)
        # Every critic's step on the same target; each has its own optimizer state (and
        # gradient norm) and dropout key.
        critic_params, critic_opt, critic_loss, q, td_error, critic_stats = critics.map(
            critic_step, in_axes=(0, 0, None, None, None, None, 0, 0))(
            state.critic_params, state.critic_opt, batch, target, weights, hyper.critic_lr,
            critics.stack(keys.critics[:critics.size]), stats(state, "critic"))
        state = with_stats(state._replace(critic_params=critic_params, critic_opt=critic_opt),
                           critic=critic_stats)
        critic_loss, (q, td_error) = critics.mean(critic_loss), critics.member((q, td_error), 0)
        if delay > 1:
            # TD3's `total_it % policy_freq == 0`, counting this update.
            state, actor_loss = jax.lax.cond((state.step + 1) % delay == 0, policy_step, policy_hold,
                                             state, batch.obs, hyper, keys.actor, bc)
        else:
            state, actor_loss = policy_step(state, batch.obs, hyper, keys.actor, bc)
        info = UpdateInfo(critic_loss, actor_loss, jnp.mean(q), target, td_error)
        return state._replace(step=state.step + 1), info

    return Agent(init, act, update, nets, obs_dim, act_dim, dtype, policy_of, critics)
