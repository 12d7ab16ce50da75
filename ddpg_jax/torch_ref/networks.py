"""The tutorial's ``Actor`` and ``Critic``: ReLU MLPs with Xavier-uniform weights.

Layers are ``fc1 … fcN`` (``N = len(hidden_sizes) + 1``), so a state dict reads
``fc1.weight, fc1.bias, …`` exactly as the tutorial's. Weights are initialised with
``nn.init.xavier_uniform_`` as in the tutorial; biases keep ``nn.Linear``'s default,
U(-1/√fan_in, 1/√fan_in). With ``layer_norm``, the critic's hidden layer ``K`` is
followed by ``lnK`` (``nn.LayerNorm``, ε 1e-5) before its ReLU, as the JAX critic.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn


def _add_layers(module: nn.Module, sizes: Sequence[int], layer_norm: bool = False) -> None:
    """Adds ``fc1 … fcN`` between consecutive ``sizes`` (children keep this order), and
    with ``layer_norm`` an ``lnK`` after each hidden ``fcK``."""
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layer = nn.Linear(fan_in, fan_out)
        nn.init.xavier_uniform_(layer.weight)
        module.add_module(f"fc{i + 1}", layer)
        if layer_norm and i < len(sizes) - 2:
            module.add_module(f"ln{i + 1}", nn.LayerNorm(fan_out, eps=1e-5))


def _mlp(module: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """ReLU after every hidden layer (after its layer norm, where there is one)."""
    layers = dict(module.named_children())
    count = sum(name.startswith("fc") for name in layers)
    for k in range(1, count):
        x = layers[f"fc{k}"](x)
        if f"ln{k}" in layers:
            x = layers[f"ln{k}"](x)
        x = F.relu(x)
    return layers[f"fc{count}"](x)


class Actor(nn.Module):
    """``state: [B, state_dim] -> action: [B, action_dim]`` in [-1, 1] (tanh output)."""

    def __init__(self, state_dim: int, action_dim: int, hidden_sizes: Sequence[int] = (256, 256)):
        super().__init__()
        _add_layers(self, [state_dim, *hidden_sizes, action_dim])

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.preact(state))

    def preact(self, state: torch.Tensor) -> torch.Tensor:
        """The output before the tanh, ``[B, action_dim]``."""
        return _mlp(self, state)


class Critic(nn.Module):
    """``(state: [B, state_dim], action: [B, action_dim]) -> Q: [B, 1]``.

    State and action are concatenated before ``fc1``, as in the tutorial.
    """

    def __init__(self, state_dim: int, action_dim: int, hidden_sizes: Sequence[int] = (256, 256),
                 layer_norm: bool = False):
        super().__init__()
        _add_layers(self, [state_dim + action_dim, *hidden_sizes, 1], layer_norm)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return _mlp(self, torch.cat([state, action], dim=-1))
