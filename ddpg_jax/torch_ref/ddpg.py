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

The config's switches, where torch has them cheaply: TD3's twin critics (``critics``,
``critic_targets`` and ``critic_optimizers`` hold two, each a module or optimizer of its
own; the target is ``min(Q1', Q2')``), target policy smoothing
(``update`` takes the standard normal under it, so a parity check can hand in JAX's),
and the policy delay; the critic's layer norm; weight decay (``optim.AdamW``); gradient
clipping by global norm (written out as optax's ``clip_by_global_norm``, which, unlike
``clip_grad_norm_``, adds no 1e-6 to the norm); the actor's pre-tanh penalty
(``w · mean(z²)`` added to the actor's loss). Critic dropout, batch norm and pixels are not here.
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
        for name in ("critic_dropout", "batch_norm", "pixels"):
            if getattr(config, name):
                raise ValueError(f"{name}={getattr(config, name)!r} is not in the torch reference; "
                                 "allowed: off")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed if seed is None else seed)
            self.actor = Actor(state_dim, action_dim, config.hidden_sizes).to(dtype)
            self.critics = [Critic(state_dim, action_dim, config.hidden_sizes,
                                   config.critic_layer_norm).to(dtype)
                            for _ in range(config.num_critics)]
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_targets = [copy.deepcopy(critic) for critic in self.critics]
        self.weight_decay = config.weight_decay
        self.actor_optimizer = self._optimizer(self.actor, config.actor_lr)
        self.critic_optimizers = [self._optimizer(critic, config.critic_lr) for critic in self.critics]

        self.replay_buffer = make_replay_buffer(config, state_dim, action_dim, dtype)
        self.noise = make_noise(config, action_dim, dtype)

        self.gamma = config.gamma
        self.tau = config.tau
        self.batch_size = config.batch_size
        self.per_beta0 = config.per_beta0
        self.per_beta_steps = config.per_beta_steps
        self.per_eps = config.per_eps
        self.grad_clip_norm = config.grad_clip_norm
        self.target_policy_noise = config.target_policy_noise
        self.target_noise_clip = config.target_noise_clip
        self.policy_delay = config.policy_delay
        self.actor_preact_penalty = config.actor_preact_penalty
        self.learning_rates = {"actor": config.actor_lr, "critic": config.critic_lr}
        self.lr_decay_steps = config.lr_decay_steps
        self.lr_final_fraction = config.lr_final_fraction
        self.bc_weight, self.bc_steps = config.bc_weight, config.bc_steps
        self.dtype = dtype
        self.updates = 0  # number of update() calls so far

    @property
    def critic(self) -> nn.Module:
        """Critic 1, the one the actor follows."""
        return self.critics[0]

    @property
    def critic_target(self) -> nn.Module:
        """Critic 1's target."""
        return self.critic_targets[0]

    @property
    def critic_optimizer(self) -> optim.Optimizer:
        """Critic 1's optimizer."""
        return self.critic_optimizers[0]

    def _optimizer(self, module: nn.Module, lr: float) -> optim.Optimizer:
        if self.weight_decay:
            return optim.AdamW(module.parameters(), lr=lr, weight_decay=self.weight_decay)
        return optim.Adam(module.parameters(), lr=lr)

    @torch.no_grad()
    def act(self, state: np.ndarray) -> torch.Tensor:
        """The deterministic action ``μ(state): [action_dim]`` in [-1, 1]."""
        state = torch.as_tensor(np.asarray(state), dtype=self.dtype).unsqueeze(0)
        return self.actor(state)[0]

    @torch.no_grad()
    def target_q(self, batch: Batch, target_noise: torch.Tensor | None = None) -> torch.Tensor:
        """``r + (1 - done) γ Q'(s', a')``, ``a' = μ'(s')`` (TD3: smoothed, and the smaller
        of the two target critics): ``[B, 1]``."""
        _, _, reward, next_state, done, gamma_n = batch
        gamma = self.gamma if gamma_n is None else gamma_n
        next_action = self.actor_target(next_state)
        if self.target_policy_noise:
            if target_noise is None:
                target_noise = torch.randn_like(next_action)
            noise = (target_noise * self.target_policy_noise).clamp(-self.target_noise_clip,
                                                                    self.target_noise_clip)
            next_action = (next_action + noise).clamp(-1.0, 1.0)
        target_q = self.critic_target(next_state, next_action)
        for critic_target in self.critic_targets[1:]:
            target_q = torch.min(target_q, critic_target(next_state, next_action))
        return reward + (1 - done) * gamma * target_q

    def _step(self, optimizer: optim.Optimizer, module: nn.Module, loss: torch.Tensor) -> None:
        optimizer.zero_grad()
        loss.backward()
        if self.grad_clip_norm:
            _clip_by_global_norm(module.parameters(), self.grad_clip_norm)
        optimizer.step()

    def _critic_step(self, critic: nn.Module, optimizer: optim.Optimizer, batch: Batch,
                     target_q: torch.Tensor, weights: torch.Tensor | None):
        current_q = critic(batch.state, batch.action)
        if weights is None:
            critic_loss = F.mse_loss(current_q, target_q)
        else:
            critic_loss = (weights[:, None] * (current_q - target_q).pow(2)).mean()
        self._step(optimizer, critic, critic_loss)
        return critic_loss.detach(), current_q.detach()

    def actor_loss(self, batch: Batch, demo_mask: torch.Tensor | None = None) -> torch.Tensor:
        """``-Q(s, μ(s)).mean()``; with ``bc_weight``, plus the behaviour-cloning term
        ``W_t · Σ m ||μ(s) - a||² / max(Σ m, 1)`` over the demo items ``m = demo_mask``,
        ``W_t`` decayed linearly to 0 over ``bc_steps`` updates (0: constant); with
        ``actor_preact_penalty``, plus ``w · mean(z²)`` of the actor's pre-tanh ``z``."""
        if not self.actor_preact_penalty:
            action = self.actor(batch.state)
            loss = -self.critic(batch.state, action).mean()
        else:
            preact = self.actor.preact(batch.state)
            action = torch.tanh(preact)
            loss = (-self.critic(batch.state, action).mean()
                    + self.actor_preact_penalty * preact.pow(2).mean())
        if self.bc_weight:
            left = min(max(1.0 - self.updates / self.bc_steps, 0.0), 1.0) if self.bc_steps else 1.0
            mask = (torch.zeros(action.shape[0], dtype=self.dtype) if demo_mask is None
                    else demo_mask.to(self.dtype))
            squared = (action - batch.action).pow(2).sum(dim=1)
            loss = loss + self.bc_weight * left * ((mask * squared).sum() / mask.sum().clamp(min=1.0))
        return loss

    def update(self, batch: Batch, weights: torch.Tensor | None = None,
               target_noise: torch.Tensor | None = None,
               demo_mask: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One DDPG update on ``batch`` (with TD3's changes where the config has them).

        Args:
          batch: B transitions (one-step, or n-step with ``gamma_n``).
          weights: ``[B]`` importance weights of the critic's squared errors (None: the
            plain mean, ``F.mse_loss``).
          target_noise: ``[B, action_dim]`` standard normal under the target policy
            smoothing (None: drawn with ``torch.randn``); unused without smoothing.
          demo_mask: ``[B]`` bool, the demonstration items (the cloning term's; None: none).

        Returns:
          ``critic_loss`` (with twin critics, the mean of both), ``actor_loss``, ``q_mean``
          (scalars), ``target_q: [B, 1]`` (the critics' regression target) and
          ``td_error: [B, 1]`` (``target_q - Q`` before the critic's step), detached.
        """
        if self.lr_decay_steps:  # linearly down to lr_final_fraction over lr_decay_steps updates
            left = min(max(1.0 - self.updates / self.lr_decay_steps, 0.0), 1.0)
            factor = self.lr_final_fraction + (1.0 - self.lr_final_fraction) * left
            for name, optimizer in [("actor", self.actor_optimizer),
                                    *(("critic", o) for o in self.critic_optimizers)]:
                for group in optimizer.param_groups:
                    group["lr"] = self.learning_rates[name] * factor
        target_q = self.target_q(batch, target_noise)
        steps = [self._critic_step(critic, optimizer, batch, target_q, weights)
                 for critic, optimizer in zip(self.critics, self.critic_optimizers, strict=True)]
        critic_loss = sum(loss for loss, _ in steps) / len(steps)
        current_q = steps[0][1]  # critic 1's

        if (self.updates + 1) % self.policy_delay == 0:  # TD3's `total_it % policy_freq == 0`
            actor_loss = self.actor_loss(batch, demo_mask)
            self._step(self.actor_optimizer, self.actor, actor_loss)
            for critic, critic_target in zip(self.critics, self.critic_targets, strict=True):
                _soft_update(critic, critic_target, self.tau)
            _soft_update(self.actor, self.actor_target, self.tau)
        else:
            with torch.no_grad():
                actor_loss = self.actor_loss(batch, demo_mask)
        self.updates += 1
        return {
            "critic_loss": critic_loss,
            "actor_loss": actor_loss.detach(),
            "q_mean": current_q.mean(),
            "target_q": target_q,
            "td_error": target_q - current_q,
        }

    def learn(self, indices: torch.Tensor, target_noise: torch.Tensor | None = None,
              demo_size: int = 0) -> dict[str, torch.Tensor]:
        """Updates on the replay buffer's slots ``indices: [B]``; with prioritized replay,
        weighs them first and sets their priorities after. ``target_noise`` as ``update``'s;
        slots below ``demo_size`` are demonstrations (the cloning term's mask).

        Returns:
          ``update``'s dict, plus ``weights: [B]`` (prioritized replay only).
        """
        batch = self.replay_buffer.sample(indices)
        demo_mask = indices < demo_size
        if not isinstance(self.replay_buffer, PrioritizedReplayBuffer):
            return self.update(batch, target_noise=target_noise, demo_mask=demo_mask)
        beta = beta_by_updates(self.per_beta0, self.per_beta_steps, self.updates)
        weights = self.replay_buffer.weights(indices, beta)
        info = self.update(batch, weights, target_noise, demo_mask)
        self.replay_buffer.update_priorities(indices, info["td_error"][:, 0].abs() + self.per_eps)
        return {**info, "weights": weights}


@torch.no_grad()
def _soft_update(net: nn.Module, target: nn.Module, tau: float) -> None:
    for param, target_param in zip(net.parameters(), target.parameters(), strict=True):
        target_param.copy_(tau * param + (1 - tau) * target_param)


@torch.no_grad()
def _clip_by_global_norm(params, max_norm: float) -> None:
    """optax's ``clip_by_global_norm``: each gradient ``g / ‖g‖ · max_norm`` where the
    global norm ``‖g‖`` reaches ``max_norm``."""
    grads = [p.grad for p in params if p.grad is not None]
    norm = torch.sqrt(sum(torch.sum(g * g) for g in grads))
    if not norm < max_norm:
        for g in grads:
            g.div_(norm).mul_(max_norm)
