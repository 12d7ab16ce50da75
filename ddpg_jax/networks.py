"""Actor and critic networks: MLPs as pure functions of their parameters.

Weights are Xavier-uniform (as the tutorial's ``nn.init.xavier_uniform_``) and biases
are drawn like PyTorch's ``nn.Linear`` default, U(-1/√fan_in, 1/√fan_in), so that the
torch reference starts from the same distribution. Layers are named ``fc1``, ``fc2``, …
after the tutorial's modules; a kernel is stored ``[fan_in, fan_out]`` (torch's weight
is its transpose).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

Params = Any  # a pytree {"fc1": {"kernel", "bias"}, ...}


def torch_bias_init(fan_in: int):
    """Initializer U(-1/√fan_in, 1/√fan_in), PyTorch's ``nn.Linear`` bias default."""
    bound = 1.0 / math.sqrt(fan_in)

    def init(key, shape, dtype=jnp.float32):
        return jax.random.uniform(key, shape, dtype, -bound, bound)

    return init


class Linear(nn.Module):
    """A dense layer with Xavier-uniform kernel and torch-default bias."""

    features: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        fan_in = x.shape[-1]
        kernel = self.param(
            "kernel", nn.initializers.xavier_uniform(), (fan_in, self.features), x.dtype
        )
        bias = self.param("bias", torch_bias_init(fan_in), (self.features,), x.dtype)
        return x @ kernel + bias


class MLP(nn.Module):
    """ReLU hidden layers, then a linear output layer.

    Each hidden layer is ``dense -> [dropout] -> [layer norm] -> ReLU`` (DroQ's order,
    Hiraoka et al. 2022); layer norms are ``lnK`` beside ``fcK``, with torch's ε 1e-5 and
    its two-pass variance. Dropout is active only when a ``dropout_key`` is given.
    """

    hidden_sizes: Sequence[int]
    out_features: int
    layer_norm: bool = False
    dropout: float = 0.0

    @nn.compact
    def __call__(self, x: jax.Array, dropout_key: jax.Array | None = None) -> jax.Array:
        for i, width in enumerate(self.hidden_sizes):
            x = Linear(width, name=f"fc{i + 1}")(x)
            if self.dropout and dropout_key is not None:
                x = dropout(jax.random.fold_in(dropout_key, i), x, self.dropout)
            if self.layer_norm:
                x = nn.LayerNorm(epsilon=1e-5, use_fast_variance=False, dtype=x.dtype,
                                 param_dtype=x.dtype, name=f"ln{i + 1}")(x)
            x = nn.relu(x)
        return Linear(self.out_features, name=f"fc{len(self.hidden_sizes) + 1}")(x)


def dropout(key: jax.Array, x: jax.Array, rate: float) -> jax.Array:
    """Inverted dropout: each unit kept with probability ``1 - rate`` and scaled by
    ``1 / (1 - rate)`` (as ``torch.nn.Dropout`` in training mode)."""
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), jnp.zeros_like(x))


class Networks(NamedTuple):
    """Pure functions of the actor and the critic.

    Attributes:
      actor_init: ``(key, obs: [obs_dim]) -> params``.
      actor: ``(params, obs: [..., obs_dim]) -> action: [..., act_dim]`` in [-1, 1].
      critic_init: ``(key, obs, act) -> params``.
      critic: ``(params, obs: [..., obs_dim], act: [..., act_dim], dropout_key=None) -> q: [...]``
        (dropout, where the critic has it, only with a key).
    """

    actor_init: Any
    actor: Any
    critic_init: Any
    critic: Any


def make_networks(obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], *,
                  critic_layer_norm: bool = False, critic_dropout: float = 0.0) -> Networks:
    """Builds the actor ``obs -> tanh(MLP(obs))`` and critic ``(obs, act) -> MLP([obs, act])``.

    Args:
      obs_dim: size of a flat observation.
      act_dim: size of a flat action.
      hidden_sizes: widths of the hidden layers (the tutorial: 256, 256).
      critic_layer_norm: layer norm in the critic's hidden layers.
      critic_dropout: dropout rate of the critic's hidden layers, applied where
        ``critic(..., dropout_key=key)`` is called with a key (the updates).
    """
    actor_mlp = MLP(tuple(hidden_sizes), act_dim)
    critic_mlp = MLP(tuple(hidden_sizes), 1, layer_norm=critic_layer_norm, dropout=critic_dropout)

    def actor_init(key, dtype=jnp.float32):
        return actor_mlp.init(key, jnp.zeros((1, obs_dim), dtype))["params"]

    def actor(params, obs):
        return jnp.tanh(actor_mlp.apply({"params": params}, obs))

    def critic_init(key, dtype=jnp.float32):
        return critic_mlp.init(key, jnp.zeros((1, obs_dim + act_dim), dtype))["params"]

    def critic(params, obs, act, dropout_key=None):
        x = jnp.concatenate([obs, act], axis=-1)
        return critic_mlp.apply({"params": params}, x, dropout_key)[..., 0]

    return Networks(actor_init, actor, critic_init, critic)
