"""The torch reference's actor (``torch_ref.networks.Actor``) as TorchScript.

The weights go through the reference's own converter (``torch_ref.convert``). The
module maps ``obs: [..., obs_dim]`` (float32) to the environment's action
``actor(obs) * (high - low) / 2 + (high + low) / 2``; its submodule ``actor`` is the
reference's ``Actor`` itself, ``obs -> a`` in [-1, 1]. It is traced (``torch.jit.trace``):
the actor has no data-dependent control flow, and the reference's layer loop is not
scriptable as written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from ddpg_jax.torch_ref.convert import params_to_state_dict
from ddpg_jax.torch_ref.networks import Actor


class Controller(nn.Module):
    """``obs -> actor(obs) * half_range + mid``: the actor's output in the environment's bounds."""

    def __init__(self, actor: Actor, low: np.ndarray, high: np.ndarray):
        super().__init__()
        self.actor = actor
        low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
        self.register_buffer("half_range", torch.from_numpy(((high - low) / 2).astype(np.float32)))
        self.register_buffer("mid", torch.from_numpy(((high + low) / 2).astype(np.float32)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs) * self.half_range + self.mid


def write_torchscript(path: Path, arrays: dict[str, np.ndarray], obs_dim: int, act_dim: int,
                      hidden_sizes: tuple[int, ...]) -> None:
    """Writes the traced ``Controller`` of the actor ``arrays`` (no batch norms) to ``path``."""
    layers = [f"fc{k + 1}" for k in range(len(hidden_sizes) + 1)]
    params = {name: {part: arrays[f"{name}.{part}"] for part in ("kernel", "bias")} for name in layers}
    actor = Actor(obs_dim, act_dim, hidden_sizes)
    actor.load_state_dict(params_to_state_dict(params, torch.float32))
    module = Controller(actor, arrays["action_low"], arrays["action_high"]).eval()
    with torch.no_grad():
        traced = torch.jit.trace(module, torch.zeros(1, obs_dim))
    traced.save(str(path))
