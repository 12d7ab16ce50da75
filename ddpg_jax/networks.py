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

    Each hidden layer is ``dense -> [batch norm] -> [dropout] -> [layer norm] -> ReLU``
    (dropout then layer norm is DroQ's order, Hiraoka et al. 2022); layer norms are
    ``lnK`` beside ``fcK``, with torch's ε 1e-5 and its two-pass variance. Dropout is
    active only when a ``dropout_key`` is given. Batch norms (Ioffe & Szegedy 2015) are
    ``bnK`` after ``fcK``, and ``bn0`` over the first ``norm_inputs`` input features; they
    use the batch's statistics when ``train`` (updating the running ones, momentum 0.99),
    the running ones otherwise.
    """

    hidden_sizes: Sequence[int]
    out_features: int
    layer_norm: bool = False
    dropout: float = 0.0
    batch_norm: bool = False
    norm_inputs: int = 0

    @nn.compact
    def __call__(self, x: jax.Array, dropout_key: jax.Array | None = None,
                 train: bool = False) -> jax.Array:
        if self.norm_inputs:
            head = _batch_norm("bn0", train, x.dtype)(x[..., :self.norm_inputs])
            x = jnp.concatenate([head, x[..., self.norm_inputs:]], axis=-1)
        for i, width in enumerate(self.hidden_sizes):
            x = Linear(width, name=f"fc{i + 1}")(x)
            if self.batch_norm:
                x = _batch_norm(f"bn{i + 1}", train, x.dtype)(x)
            if self.dropout and dropout_key is not None:
                x = dropout(jax.random.fold_in(dropout_key, i), x, self.dropout)
            if self.layer_norm:
                x = nn.LayerNorm(epsilon=1e-5, use_fast_variance=False, dtype=x.dtype,
                                 param_dtype=x.dtype, name=f"ln{i + 1}")(x)
            x = nn.relu(x)
        return Linear(self.out_features, name=f"fc{len(self.hidden_sizes) + 1}")(x)


def _batch_norm(name: str, train: bool, dtype) -> nn.BatchNorm:
    """A batch norm of the enclosing module (``stats_init`` casts its statistics to ``dtype``)."""
    return nn.BatchNorm(use_running_average=not train, momentum=0.99, epsilon=1e-5,
                        use_fast_variance=False, dtype=dtype, param_dtype=dtype, name=name)


def image_patches(x: jax.Array, kernel: int, stride: int) -> jax.Array:
    """``[N, H, W, C]`` -> ``[N, Ho, Wo, kernel * kernel * C]``: each VALID window of a
    ``kernel`` x ``kernel`` convolution with ``stride``, flattened in the kernel's
    ``(row, column, channel)`` order, made of strided slices only."""
    n, h, w, c = x.shape
    ho, wo = (h - kernel) // stride + 1, (w - kernel) // stride + 1
    cols = [jax.lax.slice(x, (0, i, j, 0), (n, i + stride * (ho - 1) + 1, j + stride * (wo - 1) + 1, c),
                          (1, stride, stride, 1)) for i in range(kernel) for j in range(kernel)]
    return jnp.stack(cols, axis=3).reshape(n, ho, wo, kernel * kernel * c)


class MatmulConv(nn.Module):
    """A VALID convolution as a matmul over ``image_patches``, with ``nn.Conv``'s
    parameters (``kernel [k, k, in, out]``, ``bias [out]``), initialisation and result up
    to float rounding.

    It exists for XLA's CPU backend, where a convolution and its gradients inside a
    while loop (``lax.scan``) run far slower than the same ops at the top level of a
    program (jax-ml/jax#12868; docs/benchmarks.md, "Pixel Pendulum"), while matmuls do
    not; the on-device loop's step is such a loop body."""

    features: int
    kernel_size: int
    stride: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        shape = (self.kernel_size, self.kernel_size, x.shape[-1], self.features)
        kernel = self.param("kernel", nn.initializers.lecun_normal(), shape, x.dtype)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), x.dtype)
        cols = image_patches(x, self.kernel_size, self.stride)
        return cols @ kernel.reshape(-1, self.features) + bias


class Encoder(nn.Module):
    """The pixel encoder (the DQN/DrQ torso): ``[..., size * size * frames]`` flat images
    -> convolutions 32-8/4, 64-4/2, 64-3/1 (ReLU, no padding) -> dense -> LayerNorm -> tanh
    features ``[..., features]``. Layers ``conv1..conv3``, ``fc`` and ``ln``.
    ``matmul_convs``: the convolutions as ``MatmulConv`` (same parameters; the on-device
    loop's choice).

    The LayerNorm is SAC-AE's and DrQ's (``nn.LayerNorm`` before the tanh, torch's epsilon
    1e-5). Without it the critic's gradient grows the dense layer's outputs to the scale of
    the returns: in Pendulum from pixels every feature sat at +-1 on every frame by 15 000
    steps, so the actor and the critic saw the same input whatever the frame."""

    size: int
    frames: int
    features: int = 50
    matmul_convs: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        lead = x.shape[:-1]
        x = x.reshape((-1, self.size, self.size, self.frames))
        for i, (width, kernel, stride) in enumerate(((32, 8, 4), (64, 4, 2), (64, 3, 1))):
            conv = (MatmulConv(width, kernel, stride, name=f"conv{i + 1}") if self.matmul_convs else
                    nn.Conv(width, (kernel, kernel), strides=stride, padding="VALID", dtype=x.dtype,
                            param_dtype=x.dtype, name=f"conv{i + 1}"))
            x = nn.relu(conv(x))
        x = Linear(self.features, name="fc")(x.reshape((x.shape[0], -1)))
        x = nn.LayerNorm(epsilon=1e-5, dtype=x.dtype, param_dtype=x.dtype, name="ln")(x)
        return jnp.tanh(x).reshape((*lead, self.features))


def dropout(key: jax.Array, x: jax.Array, rate: float) -> jax.Array:
    """Inverted dropout: each unit kept with probability ``1 - rate`` and scaled by
    ``1 / (1 - rate)`` (as ``torch.nn.Dropout`` in training mode)."""
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), jnp.zeros_like(x))


class Networks(NamedTuple):
    """Pure functions of the actor and the critic.

    Where a network has batch norms, ``stats`` (its running statistics) is required by
    ``actor``/``critic`` (which use them) and by ``actor_batch``/``critic_batch`` (which
    normalise with the batch's statistics and return the updated running ones); without
    batch norms ``stats`` is None and the ``*_batch`` functions return None for it.

    Attributes:
      actor_init: ``(key, dtype) -> params``.
      actor: ``(params, obs: [..., obs_dim], stats=None) -> action: [..., act_dim]`` in [-1, 1].
      critic_init: ``(key, dtype) -> params``.
      critic: ``(params, obs: [..., obs_dim], act: [..., act_dim], dropout_key=None,
        stats=None) -> q: [...]`` (dropout, where the critic has it, only with a key).
      stats_init: ``(dtype) -> (actor_stats, critic_stats)``, the initial running
        statistics (mean 0, variance 1; None for a network without batch norms).
      actor_batch: ``(params, obs: [B, obs_dim], stats) -> (action, stats)``.
      actor_preact_batch: ``actor_batch`` before the tanh: ``(params, obs: [B, obs_dim],
        stats) -> (preact: [B, act_dim], stats)``, with ``action = tanh(preact)`` (the
        actor's pre-activation penalty reads it).
      critic_batch: ``(params, obs: [B, obs_dim], act, stats, dropout_key=None) -> (q, stats)``.
      encode: with an encoder, ``(encoder_params, obs: [..., obs_dim]) -> x: [..., features]``;
        the critic's parameters then hold it (``critic_params["encoder"]``), and every other
        function takes the features ``x`` in place of ``obs`` (None without an encoder).
    """

    actor_init: Any
    actor: Any
    critic_init: Any
    critic: Any
    stats_init: Any = None
    actor_batch: Any = None
    critic_batch: Any = None
    encode: Any = None
    actor_preact_batch: Any = None


class Ensemble(NamedTuple):
    """``size`` members of one network, as rejax's critics: their parameters (and whatever
    else each member has: optimizer states, statistics, keys) stacked on a leading
    ``[size]`` axis, and a function of one member ``vmap``ped over it. A lone member
    (``size`` 1) keeps its own unstacked layout and the plain call: the same program and
    the same state as without an ensemble."""

    size: int

    def stack(self, members: Sequence[Any]) -> Any:
        """``size`` pytrees of one structure -> one ensemble pytree."""
        if len(members) != self.size:
            raise ValueError(f"{len(members)} members for an ensemble of {self.size}")
        return members[0] if self.size == 1 else jax.tree.map(lambda *xs: jnp.stack(xs), *members)

    def map(self, fn, in_axes: Any = 0):
        """``fn`` over the members: ``vmap(fn, in_axes)`` (``None`` for arguments that all
        members share), or ``fn`` itself for a lone member. Its outputs have the axis."""
        return fn if self.size == 1 else jax.vmap(fn, in_axes=in_axes)

    def member(self, tree: Any, i: int) -> Any:
        """Member ``i`` of an ensemble pytree (or of ``map``'s outputs)."""
        return tree if self.size == 1 else jax.tree.map(lambda x: x[i], tree)

    def min(self, x: jax.Array) -> jax.Array:
        """The smallest over the members of ``map``'s output ``x: [size, ...]``."""
        return x if self.size == 1 else jnp.min(x, axis=0)

    def mean(self, x: jax.Array) -> jax.Array:
        """The mean over the members of ``map``'s output ``x: [size, ...]``."""
        return x if self.size == 1 else jnp.mean(x, axis=0)


def make_networks(obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], *,
                  critic_layer_norm: bool = False, critic_dropout: float = 0.0,
                  batch_norm: bool = False, encoder: Encoder | None = None) -> Networks:
    """Builds the actor ``obs -> tanh(MLP(obs))`` and critic ``(obs, act) -> MLP([obs, act])``.

    Args:
      obs_dim: size of a flat observation.
      act_dim: size of a flat action.
      hidden_sizes: widths of the hidden layers (the tutorial: 256, 256).
      critic_layer_norm: layer norm in the critic's hidden layers.
      critic_dropout: dropout rate of the critic's hidden layers, applied where
        ``critic(..., dropout_key=key)`` is called with a key (the updates).
      batch_norm: Lillicrap et al.'s batch norms: on the actor's input and hidden layers,
        and on the critic's layers before the action joins (here: its observation input).
      encoder: a pixel encoder, shared: its parameters live in the critic's (trained by the
        critic's loss), and the actor reads the features it gives.
    """
    in_dim = obs_dim if encoder is None else encoder.features  # what the MLPs see
    actor_mlp = MLP(tuple(hidden_sizes), act_dim, batch_norm=batch_norm,
                    norm_inputs=in_dim if batch_norm else 0)
    critic_mlp = MLP(tuple(hidden_sizes), 1, layer_norm=critic_layer_norm, dropout=critic_dropout,
                     norm_inputs=in_dim if batch_norm else 0)

    def variables(params, stats):
        if encoder is not None:
            params = {name: part for name, part in params.items() if name != "encoder"}
        return {"params": params} if stats is None else {"params": params, "batch_stats": stats}

    def actor_init(key, dtype=jnp.float32):
        return actor_mlp.init(key, jnp.zeros((1, in_dim), dtype))["params"]

    def actor(params, obs, stats=None):
        return jnp.tanh(actor_mlp.apply(variables(params, stats), obs))

    def critic_init(key, dtype=jnp.float32):
        params = critic_mlp.init(key, jnp.zeros((1, in_dim + act_dim), dtype))["params"]
        if encoder is None:
            return params
        encoder_key = jax.random.fold_in(key, 1)
        return {**params, "encoder": encoder.init(encoder_key, jnp.zeros((1, obs_dim), dtype))["params"]}

    def encode(encoder_params, obs):
        return encoder.apply({"params": encoder_params}, obs)

    def critic(params, obs, act, dropout_key=None, stats=None):
        x = jnp.concatenate([obs, act], axis=-1)
        return critic_mlp.apply(variables(params, stats), x, dropout_key)[..., 0]

    def stats_init(dtype=jnp.float32):
        if not batch_norm:
            return None, None
        key = jax.random.PRNGKey(0)  # the statistics start at (0, 1) whatever the key
        cast = lambda tree: jax.tree.map(lambda x: x.astype(dtype), tree)  # noqa: E731
        return (cast(actor_mlp.init(key, jnp.zeros((1, in_dim), dtype))["batch_stats"]),
                cast(critic_mlp.init(key, jnp.zeros((1, in_dim + act_dim), dtype))["batch_stats"]))

    def actor_preact_batch(params, obs, stats):
        if stats is None:
            return actor_mlp.apply(variables(params, None), obs), None
        out, new = actor_mlp.apply(variables(params, stats), obs, None, True, mutable=["batch_stats"])
        return out, new["batch_stats"]

    def actor_batch(params, obs, stats):
        if stats is None:
            return actor(params, obs), None
        out, new = actor_preact_batch(params, obs, stats)
        return jnp.tanh(out), new

    def critic_batch(params, obs, act, stats, dropout_key=None):
        if stats is None:
            return critic(params, obs, act, dropout_key), None
        x = jnp.concatenate([obs, act], axis=-1)
        q, new = critic_mlp.apply(variables(params, stats), x, dropout_key, True, mutable=["batch_stats"])
        return q[..., 0], new["batch_stats"]

    return Networks(actor_init, actor, critic_init, critic, stats_init, actor_batch, critic_batch,
                    encode if encoder is not None else None, actor_preact_batch)
