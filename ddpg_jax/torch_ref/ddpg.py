"""The tutorial's ``DDPG``: four networks, two Adam optimisers, one ``update()``.

``update`` follows the tutorial line by line: the critic's ``F.mse_loss`` to the target
``r + (1 - done) γ Q'(s', μ'(s'))``, one Adam step; the actor's ``-Q(s, μ(s)).mean()``
through the critic that was just updated, one Adam step; then soft updates
``θ' ← τ θ + (1 - τ) θ'`` of both targets.

With the tutorial's upgrades: an n-step batch bootstraps with its items' own ``γ^m``
(``Batch.gamma_n``), and with prioritized replay the critic's loss is the
importance-weighted ``mean(w (Q - y)^2)``. ``learn(indices)`` is one step of the
training loop around ``update``: read the slots, weigh them (β from the update count),
update, and give the slots their new priorities ``|δ| + ε``.
"""

from __future__ import annotations

import copy

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn, optim

from ddpg_jax.config import Config
from ddpg_jax.torch_ref.networks import Actor, Critic
from ddpg_jax.torch_ref.noise import make_noise
from ddpg_jax.torch_ref.replay import (
    Batch,
    PrioritizedReplayBuffer,
    beta_by_updates,
    make_replay_buffer,
)


class DDPG:
    """Actor, critic, their targets and optimisers, a replay buffer and the noise.

    Args:
      config: the run's config (sizes, learning rates, γ, τ, buffer size, noise).
      state_dim: size of a flat observation.
      action_dim: size of a flat action.
      dtype: ``torch.float32``, or ``torch.float64`` for parity checks.
      seed: seeds the weight initialisation (default ``config.seed``); torch's global
        random state is left as it was.
    """

    def __init__(self, config: Config, state_dim: int, action_dim: int,
                 dtype: torch.dtype = torch.float32, seed: int | None = None):
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed if seed is None else seed)
            self.actor = Actor(state_dim, action_dim, config.hidden_sizes).to(dtype)
            self.critic = Critic(state_dim, action_dim, config.hidden_sizes).to(dtype)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_target = copy.deepcopy(self.critic)
        self.actor_optimizer = optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_optimizer = optim.Adam(self.critic.parameters(), lr=config.critic_lr)

        self.replay_buffer = make_replay_buffer(config, state_dim, action_dim, dtype)
        self.noise = make_noise(config, action_dim, dtype)

        self.gamma = config.gamma
        self.tau = config.tau
        self.batch_size = config.batch_size
        self.per_beta0 = config.per_beta0
        self.per_beta_steps = config.per_beta_steps
        self.per_eps = config.per_eps
        self.dtype = dtype
        self.updates = 0  # number of update() calls so far

    @torch.no_grad()
    def act(self, state: np.ndarray) -> torch.Tensor:
        """The deterministic action ``μ(state): [action_dim]`` in [-1, 1]."""
        state = torch.as_tensor(np.asarray(state), dtype=self.dtype).unsqueeze(0)
        return self.actor(state)[0]

    def update(self, batch: Batch, weights: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One DDPG update on ``batch``.

        Args:
          batch: B transitions (one-step, or n-step with ``gamma_n``).
          weights: ``[B]`` importance weights of the critic's squared errors (None: the
            plain mean, ``F.mse_loss``).

        Returns:
          ``critic_loss``, ``actor_loss``, ``q_mean`` (scalars), ``target_q: [B, 1]``
          (the critic's regression target) and ``td_error: [B, 1]`` (``target_q - Q``
          before the critic's step), detached.
        """
        state, action, reward, next_state, done, gamma_n = batch
        gamma = self.gamma if gamma_n is None else gamma_n

        with torch.no_grad():
            next_action = self.actor_target(next_state)
            target_q = self.critic_target(next_state, next_action)
            target_q = reward + (1 - done) * gamma * target_q

        current_q = self.critic(state, action)
        if weights is None:
            critic_loss = F.mse_loss(current_q, target_q)
        else:
            critic_loss = (weights[:, None] * (current_q - target_q).pow(2)).mean()
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()

        actor_loss = -self.critic(state, self.actor(state)).mean()
        self.actor_optimizer.zero_grad()
        actor_loss.backward()
        self.actor_optimizer.step()

        _soft_update(self.critic, self.critic_target, self.tau)
        _soft_update(self.actor, self.actor_target, self.tau)
        self.updates += 1
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "q_mean": current_q.detach().mean(),
            "target_q": target_q,
            "td_error": (target_q - current_q).detach(),
        }

    def learn(self, indices: torch.Tensor) -> dict[str, torch.Tensor]:
        """Updates on the replay buffer's slots ``indices: [B]``; with prioritized replay,
        weighs them first and sets their priorities after.

        Returns:
          ``update``'s dict, plus ``weights: [B]`` (prioritized replay only).
        """
        batch = self.replay_buffer.sample(indices)
        if not isinstance(self.replay_buffer, PrioritizedReplayBuffer):
            return self.update(batch)
        beta = beta_by_updates(self.per_beta0, self.per_beta_steps, self.updates)
        weights = self.replay_buffer.weights(indices, beta)
        info = self.update(batch, weights)
        self.replay_buffer.update_priorities(indices, info["td_error"][:, 0].abs() + self.per_eps)
        return {**info, "weights": weights}


@torch.no_grad()
def _soft_update(net: nn.Module, target: nn.Module, tau: float) -> None:
    for param, target_param in zip(net.parameters(), target.parameters(), strict=True):
        target_param.copy_(tau * param + (1 - tau) * target_param)
