"""A sum tree in one flat array: batched updates, batched prefix-sum search, the total.

``make_sum_tree(capacity, fanout)`` returns pure, jit-able functions over a float32
array ``[size]`` (``size`` about ``capacity * fanout / (fanout - 1)``). Each node holds
the sum of its ``fanout`` children; the leaves are the ``capacity`` slots of a buffer.
A search costs ``O(B · fanout · log_fanout(capacity))`` and an update the same, so the
capacity enters only through the depth.

Layout, level by level from the root, each level padded to a multiple of ``fanout``::

    [root, pad.. | level 1 | level 2 | ... | leaves 0 .. capacity-1, pad..]

The children of node ``q`` of level ``l`` are nodes ``q·fanout .. q·fanout + fanout - 1``
of level ``l + 1``: one contiguous run, so one level of a search is one row gather
``tree[offset[l + 1] + q·fanout + arange(fanout)]``. With the default fanout 8 a row is
32 bytes, and a search touches ``log_8(capacity)`` rows per target instead of the
``log_2(capacity)`` scattered pairs of a binary tree: about 6× faster here at capacity
100 000 (see ``experiments/bench/replay_speed.py``). ``fanout=2`` is the textbook binary
tree; the tests run both. The offsets are static Python integers, so the code ports to
numpy or torch line for line.

Padding and slots never written hold 0, and ``find`` never returns a leaf of value 0.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp


class SumTree(NamedTuple):
    """Functions over a tree array ``[size]``; none is jitted (the caller jits).

    ``init() -> tree``; ``update(tree, indices, values) -> tree``;
    ``find(tree, targets) -> indices``; ``total(tree) -> []``; ``get(tree, indices)``;
    ``leaves(tree) -> [capacity]``.
    """

    init: Any
    update: Any
    find: Any
    total: Any
    get: Any
    leaves: Any
    capacity: int
    fanout: int
    size: int
    depth: int


def layout(capacity: int, fanout: int) -> tuple[list[int], list[int]]:
    """Level sizes and offsets, root level first; each size a multiple of ``fanout``."""
    sizes = []
    n = capacity
    while True:
        padded = -(-n // fanout) * fanout
        sizes.append(padded)
        parents = padded // fanout
        if parents == 1:
            break
        n = parents
    sizes.append(fanout)  # the root level: the root at offset 0, then padding
    sizes.reverse()
    offsets = [0]
    for s in sizes[:-1]:
        offsets.append(offsets[-1] + s)
    return sizes, offsets


def last_writer(indices: jax.Array) -> jax.Array:
    """``[B]`` bool: True where no later entry of ``indices`` names the same slot.

    With duplicates, a batched write must keep the last value, as a sequential loop
    would; XLA leaves the order of duplicate scatter writes unspecified, so the others
    are dropped explicitly. A stable sort groups equal indices in their batch order and
    the last of each group wins: ``O(B log B)``, independent of the capacity.
    """
    batch = indices.shape[0]
    order = jnp.argsort(indices, stable=True)
    sorted_idx = indices[order]
    last_sorted = jnp.concatenate([sorted_idx[1:] != sorted_idx[:-1], jnp.ones((1,), bool)])
    return jnp.zeros((batch,), bool).at[order].set(last_sorted)


def make_sum_tree(capacity: int, fanout: int = 8, dtype=jnp.float32) -> SumTree:
    """Builds the sum-tree functions for ``capacity`` leaves.

    Args:
      capacity: number of leaves (buffer slots).
      fanout: children per node, >= 2.
      dtype: float dtype of the tree.

    Raises:
      ValueError: on a capacity < 1 or a fanout < 2.
    """
    if not isinstance(capacity, int) or isinstance(capacity, bool) or capacity < 1:
        raise ValueError(f"capacity={capacity!r} is invalid; allowed: an integer >= 1")
    if not isinstance(fanout, int) or isinstance(fanout, bool) or fanout < 2:
        raise ValueError(f"fanout={fanout!r} is invalid; allowed: an integer >= 2")
    sizes, offsets = layout(capacity, fanout)
    depth = len(sizes) - 1
    size = offsets[-1] + sizes[-1]
    leaf_offset = offsets[-1]
    row = jnp.arange(fanout)

    def init() -> jax.Array:
        """An all-zero tree ``[size]``."""
        return jnp.zeros((size,), dtype)

    def total(tree: jax.Array) -> jax.Array:
        """The sum of all leaves (the root), ``[]``."""
        return tree[0]

    def get(tree: jax.Array, indices: jax.Array) -> jax.Array:
        """Leaf values at ``indices: [B]`` -> ``[B]``."""
        return tree[leaf_offset + indices]

    def leaves(tree: jax.Array) -> jax.Array:
        """All leaves, ``[capacity]``."""
        return tree[leaf_offset : leaf_offset + capacity]

    def update(tree: jax.Array, indices: jax.Array, values: jax.Array) -> jax.Array:
        """Sets leaves ``indices: [B]`` to ``values: [B]`` and recomputes their ancestors.

        Duplicate indices are allowed: the last occurrence wins, exactly as a loop of
        single updates. Indices outside ``[0, capacity)`` are skipped, so a caller can
        mask entries without a branch. Each ancestor is recomputed as the sum of its
        children (not shifted by a delta), so rounding never accumulates over many
        updates, and every node is a function of the current leaves only, whatever the
        order of updates.

        Args:
          tree: ``[size]``.
          indices: ``[B]`` int leaf slots; those outside ``[0, capacity)`` are skipped.
          values: ``[B]`` non-negative leaf values.

        Returns:
          The new tree.
        """
        indices = jnp.asarray(indices, jnp.int32)
        values = jnp.asarray(values, tree.dtype)
        valid = (indices >= 0) & (indices < capacity)
        write = valid & last_writer(indices)
        # Skipped entries and the losers of a duplicate write go out of bounds, dropped.
        tree = tree.at[jnp.where(write, leaf_offset + indices, size)].set(values, mode="drop")
        # A skipped entry recomputes the ancestors of leaf 0 from unchanged children: a no-op.
        pos = jnp.where(valid, indices, 0)
        for level in range(depth - 1, -1, -1):
            pos = pos // fanout
            children = tree[offsets[level + 1] + pos[:, None] * fanout + row]
            # Duplicate parents all write the same sum, so their order does not matter.
            tree = tree.at[offsets[level] + pos].set(jnp.sum(children, axis=-1))
        return tree

    def find(tree: jax.Array, targets: jax.Array) -> jax.Array:
        """Prefix-sum search: for each target, the leaf ``i`` with
        ``sum(leaves[:i]) <= target < sum(leaves[:i + 1])``.

        In exact arithmetic this is ``searchsorted(cumsum(leaves), target, "right")``.
        In float32 a node's stored sum, the prefix sums of its children and the running
        remainder of the target disagree by rounding, so a plain descent can step into a
        child whose sum is 0 (a leaf of priority 0, a slot never written, the padding),
        most often for targets at or next to the total. The guard: at each level the
        descent takes the first child with a positive sum whose prefix sum exceeds the
        remainder, and if there is none (the remainder overshoots), the last child with
        a positive sum. From a root > 0 it therefore always ends on a leaf > 0; targets
        ``>= total`` return the last positive leaf. Only an all-zero tree returns a leaf
        of value 0 (slot 0).

        Args:
          tree: ``[size]``.
          targets: ``[B]`` in ``[0, total)``.

        Returns:
          ``[B]`` int32 leaf indices.
        """
        remainder = jnp.asarray(targets, tree.dtype)
        pos = jnp.zeros(remainder.shape, jnp.int32)
        for level in range(1, depth + 1):
            children = tree[offsets[level] + pos[:, None] * fanout + row]  # [B, fanout]
            prefix = jnp.cumsum(children, axis=-1)
            positive = children > 0
            ahead = (prefix > remainder[:, None]) & positive
            # With no positive child at all (only in an all-zero tree), child 0 keeps
            # the descent on stored nodes.
            last_positive = jnp.where(
                jnp.any(positive, axis=-1), (fanout - 1) - jnp.argmax(positive[:, ::-1], axis=-1), 0
            )
            child = jnp.where(jnp.any(ahead, axis=-1), jnp.argmax(ahead, axis=-1), last_positive)
            exclusive = jnp.concatenate([jnp.zeros_like(prefix[:, :1]), prefix[:, :-1]], axis=-1)
            before = jnp.take_along_axis(exclusive, child[:, None], axis=-1)[:, 0]
            remainder = jnp.maximum(remainder - before, 0.0)
            pos = pos * fanout + child.astype(jnp.int32)
        return pos

    return SumTree(init, update, find, total, get, leaves, capacity, fanout, size, depth)
