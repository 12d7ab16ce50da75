"""A uniform ring buffer over a pytree of fixed-shape arrays (after flashbax's item buffer).

The state holds ``capacity`` slots per leaf, the next write position and the number of
filled slots. ``add`` writes one item in place (donate the state under ``jit``);
``sample`` draws indices uniformly from the filled part only, so its cost depends on
the batch size and never on the capacity.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class Transition(NamedTuple):
    """One stored step. ``terminated`` is 1.0 where bootstrapping must stop.

    Shapes (one item): obs ``[obs_dim]``, action ``[act_dim]`` (unscaled, in [-1, 1]),
    reward ``[]``, next_obs ``[obs_dim]``, terminated ``[]``, episode_end ``[]``.

    ``episode_end`` is 1.0 on the last step of an episode, terminated or truncated
    alike: n-step windows (``replay.nstep``) stop there. None leaves it out of the
    stored pytree (a one-step buffer does not need it).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    episode_end: jax.Array | None = None


class RingState(NamedTuple):
    """Buffer contents ``data`` (leaves ``[capacity, ...]``), write position and fill level."""

    data: Any
    insert_pos: jax.Array  # int32 []
    size: jax.Array  # int32 []


class BufferSample(NamedTuple):
    """A sampled batch: items (leaves ``[B, ...]``), their slot indices ``[B]`` and
    importance weights ``[B]`` (all ones for uniform sampling)."""

    experience: Any
    indices: jax.Array
    weights: jax.Array


class RingBuffer(NamedTuple):
    """``init(example) -> state``; ``add(state, item) -> state``;
    ``sample(key, state, batch_size) -> BufferSample``; ``can_sample(state, n) -> bool``."""

    init: Any
    add: Any
    sample: Any
    can_sample: Any
    capacity: int


def make_ring_buffer(capacity: int) -> RingBuffer:
    """Builds a uniform ring buffer of ``capacity`` items.

    Args:
      capacity: number of slots; once full, the oldest item is overwritten.

    Raises:
      ValueError: if ``capacity`` is not a positive integer.
    """
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity={capacity!r} is invalid; allowed: an integer >= 1")

    def init(example: Any) -> RingState:
        """``example`` is one item (no leading axis); its shapes and dtypes fix the slots."""
        data = jax.tree.map(
            lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.asarray(x).dtype), example
        )
        return RingState(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def add(state: RingState, item: Any) -> RingState:
        pos = state.insert_pos
        data = jax.tree.map(
            lambda buf, x: jax.lax.dynamic_update_index_in_dim(buf, x.astype(buf.dtype), pos, 0),
            state.data,
            item,
        )
        return RingState(
            data,
            (pos + 1) % capacity,
            jnp.minimum(state.size + 1, capacity),
        )

    def sample(key: jax.Array, state: RingState, batch_size: int) -> BufferSample:
        """Uniform over the ``size`` filled slots; call only when ``size >= 1``."""
        indices = jax.random.randint(key, (batch_size,), 0, jnp.maximum(state.size, 1))
        experience = jax.tree.map(lambda buf: jnp.take(buf, indices, axis=0, mode="clip"), state.data)
        weights = jnp.ones((batch_size,), jnp.float32)
        return BufferSample(experience, indices, weights)

    def can_sample(state: RingState, min_size: int) -> jax.Array:
        return state.size >= min_size

    return RingBuffer(init, add, sample, can_sample, capacity)
