"""The replay buffers: the tutorial's ``ReplayBuffer``, ``NStepReplayBuffer`` and
``PrioritizedReplayBuffer``, with the gaps of its upgrade listings fixed.

``ReplayBuffer``: the tutorial keeps a ``deque`` of tuples and draws a batch with
``random.sample``. This one keeps preallocated tensors, overwrites the oldest slot once
full, and returns the transitions at the slot ``indices`` it is given. The training loop
draws those indices uniformly *with* replacement from the filled slots, as the JAX ring
buffer does, so that both implementations can read the same batches from the same slots.

``NStepReplayBuffer``: the tutorial's design, a deque of the last ``n`` one-step
transitions that turns into one n-step item ``(s_t, a_t, Σ γ^k r_{t+k}, s'_{t+m-1},
done_{t+m-1})`` whenever it is full. Fixed here:

- The tail flush. The tutorial clears the deque at ``done``, dropping the last ``n - 1``
  starts of every episode; here, at every episode end, each start still in the deque is
  written with its shorter window (``m < n``).
- The episode end. The tutorial cuts windows only at ``done``; with bootstrapping through
  truncation (``done = terminated``) its windows would run into the next episode. Here
  they stop at every episode end, terminated or truncated, and ``done`` (no bootstrap)
  is the last step's flag.
- ``γ^m``. Each item keeps its own bootstrap factor ``γ^m`` (``Batch.gamma_n``), so the
  target of a shortened window is ``R + (1 - done) γ^m Q'(s', μ'(s'))``.
- The slot. An item is written into the slot of its first step, which the one-step push
  of that step reserved (and took out of sampling) until the item is complete. So slot
  ``i`` holds the item that starts at the ``i``-th stored step, as the JAX buffer, which
  assembles the same windows at sample time, numbers it (``ddpg_jax.replay.nstep``).

``PrioritizedReplayBuffer``: the tutorial's design (a flat priority array, ``P(i) =
p_i^α / Σ p^α``, weights ``(N · P(i))^-β`` divided by the batch's largest, new items at
the maximum priority) over the n-step buffer above (``n = 1`` is the tutorial's one-step
buffer). Fixed here:

- Priority updates after each update: ``DDPG.learn`` sets ``p = |δ| + ε`` for the
  sampled slots every time (the tutorial defines ``update_priorities`` but its update
  never calls it).
- The maximum priority is the largest ever set (Schaul et al.), not the current array's
  maximum, which falls whenever the top item's priority is lowered.
- A priority of 0 is never drawn (``0 ** 0`` is 1 in numpy and torch): slots not yet
  ready or never written have priority 0.
- The draw is stratified, as the JAX buffer's: target ``b`` is ``(b + u_b) · Σ p^α / B``,
  found by ``searchsorted`` in the cumulative sum (the tutorial's ``np.random.choice``
  over the normalised probabilities, written out).
- Priorities, ``p^α`` and the weights are in the buffer's dtype (the tutorial's float32,
  or float64 for parity checks).
"""

from __future__ import annotations

from collections import deque
from typing import NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """A batch of transitions: state/next_state ``[B, state_dim]``, action
    ``[B, action_dim]`` (in [-1, 1]), reward ``[B, 1]``, done ``[B, 1]`` (1: no bootstrap),
    and ``gamma_n [B, 1]``, the bootstrap factor ``γ^m`` of an m-step item (None: the
    agent's γ, a one-step batch)."""

    state: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_state: torch.Tensor
    done: torch.Tensor
    gamma_n: torch.Tensor | None = None


def _row(x, dtype: torch.dtype) -> torch.Tensor:
    return torch.as_tensor(np.asarray(x), dtype=dtype)


class ReplayBuffer:
    """``push(state, action, reward, next_state, done)``; ``sample(indices) -> Batch``."""

    def __init__(self, capacity: int, state_dim: int, action_dim: int,
                 dtype: torch.dtype = torch.float32):
        self.capacity = capacity
        self.state = torch.zeros((capacity, state_dim), dtype=dtype)
        self.action = torch.zeros((capacity, action_dim), dtype=dtype)
        self.reward = torch.zeros((capacity, 1), dtype=dtype)
        self.next_state = torch.zeros((capacity, state_dim), dtype=dtype)
        self.done = torch.zeros((capacity, 1), dtype=dtype)
        self.position = 0  # the slot the next push writes
        self.size = 0

    def write(self, slot: int, state, action, reward, next_state, done) -> None:
        """Stores one transition in ``slot``."""
        self.state[slot] = _row(state, self.state.dtype)
        self.action[slot] = _row(action, self.action.dtype)
        self.reward[slot, 0] = float(reward)
        self.next_state[slot] = _row(next_state, self.state.dtype)
        self.done[slot, 0] = float(done)

    def push(self, state, action, reward, next_state, done, episode_end: bool = False) -> None:
        """Stores one transition; ``done`` is 1 where the target must not bootstrap.
        (``episode_end`` is for the n-step buffer; a one-step item ignores it.)"""
        self.write(self.position, state, action, reward, next_state, done)
        self.position = (self.position + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, indices: torch.Tensor) -> Batch:
        """The transitions in slots ``indices: [B]`` (each in ``[0, len(self))``)."""
        return Batch(self.state[indices], self.action[indices], self.reward[indices],
                     self.next_state[indices], self.done[indices])

    def is_ready(self, indices: torch.Tensor) -> bool:
        """Whether every slot of ``indices`` holds a transition."""
        return bool(((indices >= 0) & (indices < self.size)).all())

    def num_ready(self) -> int:
        return self.size

    def can_sample(self, min_size: int) -> bool:
        return self.num_ready() >= min_size

    def draw(self, generator: torch.Generator, batch_size: int) -> torch.Tensor:
        """``[batch_size]`` slots, uniform with replacement over the stored transitions."""
        return torch.randint(0, self.size, (batch_size,), generator=generator)

    def __len__(self) -> int:
        return self.size


class NStepReplayBuffer:
    """n-step items ``(s_t, a_t, R, s', done, γ^m)``, one per stored step, in the slot of
    the step they start at. ``len`` counts stored steps; ``num_ready`` the complete items.

    Args:
      capacity: slots (one per environment step kept).
      state_dim, action_dim: sizes of a flat state and action.
      n_step: n, the longest window.
      gamma: γ of the returns.
      dtype: the tensors' dtype.
    """

    def __init__(self, capacity: int, state_dim: int, action_dim: int, n_step: int = 3,
                 gamma: float = 0.99, dtype: torch.dtype = torch.float32):
        self.items = ReplayBuffer(capacity, state_dim, action_dim, dtype)
        self.gamma_n = torch.zeros((capacity, 1), dtype=dtype)
        self.ready = torch.zeros(capacity, dtype=torch.bool)
        self.capacity = capacity
        self.n_step = n_step
        self.gamma = gamma
        self.n_step_buffer: deque = deque()  # (slot, state, action, reward, next_state, done)
        self.position = 0
        self.size = 0

    def push(self, state, action, reward, next_state, done, episode_end: bool) -> None:
        """Adds one step. ``done``: the target must not bootstrap from ``next_state``;
        ``episode_end``: the episode ends here (terminated or truncated)."""
        slot = self.position
        self._set_ready(slot, False)  # the item that started here is overwritten
        self.position = (slot + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        self.n_step_buffer.append((slot, state, action, float(reward), next_state, float(done)))
        if len(self.n_step_buffer) == self.n_step:
            self._store_oldest()
        if episode_end:
            while self.n_step_buffer:  # the tail flush: every start gets its item
                self._store_oldest()

    def _store_oldest(self) -> None:
        """Writes the item of the oldest start in the deque, its window the whole deque."""
        window = list(self.n_step_buffer)
        slot, state, action, _, _, _ = window[0]
        _, _, _, _, next_state, done = window[-1]
        reward = 0.0
        for i, step in enumerate(window):
            reward += step[3] * (self.gamma ** i)
        self.items.write(slot, state, action, reward, next_state, done)
        self.gamma_n[slot, 0] = self.gamma ** len(window)
        self._set_ready(slot, True)
        self.n_step_buffer.popleft()

    def _set_ready(self, slot: int, ready: bool) -> None:
        self.ready[slot] = ready

    def sample(self, indices: torch.Tensor) -> Batch:
        """The items in slots ``indices: [B]``, all ready.

        Raises:
          ValueError: if a slot holds no complete item.
        """
        if not self.is_ready(indices):
            raise ValueError("sampled a slot that holds no complete n-step item")
        i = self.items
        return Batch(i.state[indices], i.action[indices], i.reward[indices],
                     i.next_state[indices], i.done[indices], self.gamma_n[indices])

    def is_ready(self, indices: torch.Tensor) -> bool:
        inside = (indices >= 0) & (indices < self.capacity)
        return bool(inside.all()) and bool(self.ready[indices].all())

    def num_ready(self) -> int:
        return int(self.ready.sum())

    def can_sample(self, min_size: int) -> bool:
        return self.num_ready() >= min_size

    def draw(self, generator: torch.Generator, batch_size: int) -> torch.Tensor:
        """``[batch_size]`` slots, uniform with replacement over the ready items."""
        ready = torch.nonzero(self.ready).flatten()
        return ready[torch.randint(0, len(ready), (batch_size,), generator=generator)]

    def __len__(self) -> int:
        return self.size


def beta_by_updates(beta0: float, beta_steps: int, updates: int) -> float:
    """β after ``updates`` updates: linear from ``beta0`` to 1 at ``beta_steps``."""
    return 1.0 - (1.0 - beta0) * max(1.0 - updates / beta_steps, 0.0)


class PrioritizedReplayBuffer(NStepReplayBuffer):
    """Proportional prioritized replay over n-step items (``n_step = 1``: one-step).

    Args:
      capacity, state_dim, action_dim, n_step, gamma, dtype: as ``NStepReplayBuffer``.
      alpha: α, how strongly priorities skew sampling (0: uniform over ready items).
    """

    def __init__(self, capacity: int, state_dim: int, action_dim: int, alpha: float = 0.6,
                 n_step: int = 1, gamma: float = 0.99, dtype: torch.dtype = torch.float32):
        self.priorities = torch.zeros(capacity, dtype=dtype)  # raw p; 0: never drawn
        self.max_priority = 1.0
        self.alpha = alpha
        # p^α is capped as in the JAX buffer, so that Σ p^α stays finite.
        self.cap = float(torch.finfo(dtype).max) / (2 * capacity)
        super().__init__(capacity, state_dim, action_dim, n_step, gamma, dtype)

    def _set_ready(self, slot: int, ready: bool) -> None:
        super()._set_ready(slot, ready)
        # A new item enters at the largest priority so far; one that is gone, at 0.
        self.priorities[slot] = self.max_priority if ready else 0.0

    def powered(self) -> torch.Tensor:
        """``p^α [capacity]`` (capped; 0 where ``p = 0``, whatever α)."""
        p = self.priorities
        positive = p > 0
        powered = torch.clamp(torch.where(positive, p, 1.0) ** self.alpha, max=self.cap)
        return torch.where(positive, powered, 0.0)

    def find(self, uniforms: torch.Tensor) -> torch.Tensor:
        """Stratified proportional draw: ``uniforms [B]`` in [0, 1) -> ``[B]`` slots.

        Slot ``i`` is the one with ``cumsum[i-1] <= (b + u_b) Σp^α / B < cumsum[i]``;
        a target at or past the end (rounding) takes the last slot with ``p > 0``.
        """
        powered = self.powered()
        total = powered.sum()
        batch = uniforms.shape[0]
        targets = (torch.arange(batch, dtype=powered.dtype) + uniforms) * (total / batch)
        slots = torch.searchsorted(torch.cumsum(powered, 0), targets, right=True)
        last_positive = int(torch.nonzero(powered).max())
        slots = torch.where(slots < self.capacity, slots, last_positive)
        return torch.where(powered[slots] > 0, slots, last_positive)

    def draw(self, generator: torch.Generator, batch_size: int) -> torch.Tensor:
        uniforms = torch.rand(batch_size, generator=generator, dtype=self.priorities.dtype)
        return self.find(uniforms)

    def weights(self, indices: torch.Tensor, beta: float) -> torch.Tensor:
        """Importance weights ``(N · P(i))^-β / max_batch`` of ``indices [B]`` -> ``[B]``,
        with ``N`` the stored steps."""
        powered = self.powered()
        probs = powered[indices] / powered.sum()
        weights = (self.size * probs) ** (-beta)
        return weights / weights.max()

    def update_priorities(self, indices: torch.Tensor, priorities: torch.Tensor) -> None:
        """Sets ``p`` of the sampled slots; with duplicate slots the last one wins, as in
        the tutorial's loop."""
        for idx, prio in zip(indices.tolist(), priorities.tolist(), strict=True):
            self.priorities[idx] = prio
        self.max_priority = max(self.max_priority, float(priorities.max()))

    def can_sample(self, min_size: int) -> bool:
        return self.num_ready() >= min_size and bool(self.priorities.sum() > 0)


def make_replay_buffer(config, state_dim: int, action_dim: int, dtype: torch.dtype = torch.float32):
    """The buffer ``config.buffer`` and ``config.n_step`` ask for: the plain
    ``ReplayBuffer`` for uniform one-step replay, else ``NStepReplayBuffer`` or
    ``PrioritizedReplayBuffer``."""
    if config.buffer == "prioritized":
        return PrioritizedReplayBuffer(config.buffer_size, state_dim, action_dim, config.per_alpha,
                                       config.n_step, config.gamma, dtype)
    if config.n_step > 1:
        return NStepReplayBuffer(config.buffer_size, state_dim, action_dim, config.n_step,
                                 config.gamma, dtype)
    return ReplayBuffer(config.buffer_size, state_dim, action_dim, dtype)

