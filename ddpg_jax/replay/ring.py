"""A ring buffer over a pytree of fixed-shape arrays (after flashbax's item buffer).

The state holds ``capacity`` slots per leaf, the next write position and the number of
filled slots. ``add`` writes one item in place (donate the state under ``jit``). The
replay buffers (``uniform``, ``prioritized``) store their items in it and sample.

A ring with ``reserved = D > 0`` keeps its first ``D`` slots for items written once, by
``load`` (demonstrations, as DDPGfD keeps them: Vecerik et al. 2017, arXiv:1707.08817):
``add`` then cycles over slots ``D .. capacity - 1`` only, so nothing overwrites them.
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
    """``init(example) -> state``; ``add(state, item) -> state``; ``load(state, items) ->
    state`` (the reserved prefix; None without one)."""

    init: Callable[[Any], RingState]
    add: Callable[[RingState, Any], RingState]
    capacity: int
    reserved: int = 0
    load: Callable[[RingState, Any], RingState] | None = None


def make_ring_buffer(capacity: int, reserved: int = 0) -> RingBuffer:
    """Builds a ring buffer of ``capacity`` items.

    Args:
      capacity: number of slots; once full, the oldest item is overwritten.
      reserved: slots ``0 .. reserved - 1`` hold the items of one ``load`` (call it on a
        new state, before any ``add``) and are never overwritten; 0: none.

    Raises:
      ValueError: if ``capacity`` is not a positive integer, or ``reserved`` leaves no slot
        for ``add``.
    """
    if not isinstance(capacity, int) or capacity < 1:
        raise ValueError(f"capacity={capacity!r} is invalid; allowed: an integer >= 1")
    if not isinstance(reserved, int) or not 0 <= reserved < capacity:
        raise ValueError(f"reserved={reserved!r} is invalid; allowed: an integer in [0, {capacity - 1}]")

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
        if reserved:
            after = jnp.where(pos + 1 >= capacity, reserved, pos + 1).astype(pos.dtype)
        else:
            after = (pos + 1) % capacity
        return RingState(data, after, jnp.minimum(state.size + 1, capacity))

    def load(state: RingState, items: Any) -> RingState:
        """Writes ``items`` (leaves ``[reserved, ...]``) into the reserved slots of a new
        state; the next ``add`` writes slot ``reserved``."""
        for x in jax.tree.leaves(items):
            if jnp.shape(x)[:1] != (reserved,):
                raise ValueError(f"items of shape {jnp.shape(x)} are invalid; allowed: "
                                 f"{reserved} items (the reserved slots) on the first axis")
        data = jax.tree.map(lambda buf, x: buf.at[:reserved].set(jnp.asarray(x, buf.dtype)),
                            state.data, items)
        filled = jnp.asarray(reserved, jnp.int32)
        return RingState(data, filled, filled)

    return RingBuffer(init, add, capacity, reserved, load if reserved else None)
