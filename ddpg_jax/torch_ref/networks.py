"""The tutorial's ``Actor`` and ``Critic``: ReLU MLPs with Xavier-uniform weights.

Layers are ``fc1 … fcN`` (``N = len(hidden_sizes) + 1``), so a state dict reads
``fc1.weight, fc1.bias, …`` exactly as the tutorial's. Weights are initialised with
``nn.init.xavier_uniform_`` as in the tutorial; biases keep ``nn.Linear``'s default,
U(-1/√fan_in, 1/√fan_in).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def _add_layers(module: nn.Module, sizes: Sequence[int]) -> None:
    """Adds ``fc1 … fcN`` between consecutive ``sizes`` (children keep this order)."""
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layer = nn.Linear(fan_in, fan_out)
        nn.init.xavier_uniform_(layer.weight)
        module.add_module(f"fc{i + 1}", layer)


def _mlp(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """ReLU after every layer but the last."""
    *hidden, out = module.children()
    for layer in hidden:
        x = F.relu(layer(x))
    return out(x)


class Actor(nn.Module):
    """``state: [B, state_dim] -> action: [B, action_dim]`` in [-1, 1] (tanh output)."""

    def __init__(self, state_dim: int, action_dim: int, hidden_sizes: Sequence[int] = (256, 256)):
        super().__init__()
        _add_layers(self, [state_dim, *hidden_sizes, action_dim])

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(_mlp(self, state))


class Critic(nn.Module):
    """``(state: [B, state_dim], action: [B, action_dim]) -> Q: [B, 1]``.

    State and action are concatenated before ``fc1``, as in the tutorial.
    """

    def __init__(self, state_dim: int, action_dim: int, hidden_sizes: Sequence[int] = (256, 256)):
        super().__init__()
        _add_layers(self, [state_dim + action_dim, *hidden_sizes, 1])

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return _mlp(self, torch.cat([state, action], dim=-1))
