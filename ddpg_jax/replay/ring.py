"""A ring buffer over a pytree of fixed-shape arrays (after flashbax's item buffer).

The state holds ``capacity`` slots per leaf, the next write position and the number of
filled slots. ``add`` writes one item in place (donate the state under ``jit``). The
replay buffers (``uniform``, ``prioritized``) store their items in it and sample.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class RingState(NamedTuple):
    """Buffer contents ``data`` (leaves ``[capacity, ...]``), write position and fill level."""

    data: Any
    insert_pos: jax.Array  # int32 []
    size: jax.Array  # int32 []


class RingBuffer(NamedTuple):
    """``init(example) -> state``; ``add(state, item) -> state``."""

    init: Callable[[Any], RingState]
    add: Callable[[RingState, Any], RingState]
    capacity: int


def make_ring_buffer(capacity: int) -> RingBuffer:
    """Builds a ring buffer of ``capacity`` items.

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

    return RingBuffer(init, add, capacity)
