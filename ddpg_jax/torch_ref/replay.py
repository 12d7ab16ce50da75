"""The replay buffer: a ring of the last ``capacity`` transitions.

The tutorial keeps a ``deque`` of tuples and draws a batch with ``random.sample``. This
one keeps preallocated tensors, overwrites the oldest slot once full, and returns the
transitions at the slot ``indices`` it is given. The training loop draws those indices
uniformly *with* replacement from the filled slots, as the JAX ring buffer does, so that
both implementations can read the same batches from the same slots.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """A batch of transitions: state/next_state ``[B, state_dim]``, action
    ``[B, action_dim]`` (in [-1, 1]), reward ``[B, 1]``, done ``[B, 1]`` (1: no bootstrap)."""

    state: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    next_state: torch.Tensor
    done: torch.Tensor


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

    def push(self, state, action, reward, next_state, done) -> None:
        """Stores one transition; ``done`` is 1 where the target must not bootstrap."""
        i = self.position
        self.state[i] = torch.as_tensor(np.asarray(state), dtype=self.state.dtype)
        self.action[i] = torch.as_tensor(np.asarray(action), dtype=self.action.dtype)
        self.reward[i, 0] = float(reward)
        self.next_state[i] = torch.as_tensor(np.asarray(next_state), dtype=self.state.dtype)
        self.done[i, 0] = float(done)
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, indices: torch.Tensor) -> Batch:
        """The transitions in slots ``indices: [B]`` (each in ``[0, len(self))``)."""
        return Batch(self.state[indices], self.action[indices], self.reward[indices],
                     self.next_state[indices], self.done[indices])

    def __len__(self) -> int:
        return self.size
