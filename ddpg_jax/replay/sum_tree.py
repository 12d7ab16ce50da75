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
``tree[offset[l + 1] + q·fanout + arange(fanout)]``. With the default fanout 16 a row
is 64 bytes, one cache line (levels start at multiples of 16), and a search or an
update touches ``log_16(capacity)`` rows per item instead of the ``log_2(capacity)``
scattered pairs of a binary tree (why 16: ``experiments/per_nstep/README.md``).
``fanout=2`` is the textbook binary tree. The offsets are static Python integers, so the
code ports to numpy or torch line for line.

Padding and slots never written hold 0, and ``find`` never returns a leaf of value 0.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

PAIRWISE_MAX = 1024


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
    are dropped explicitly. Up to ``PAIRWISE_MAX`` entries, a ``[B, B]`` comparison (one
    fused loop, much cheaper here than a sort at B = 128); above, a stable sort groups
    equal indices in batch order and the last of each group wins (``O(B log B)``).
    Neither depends on the capacity.
    """
    batch = indices.shape[0]
    if batch <= PAIRWISE_MAX:
        later = jnp.arange(batch)[None, :] > jnp.arange(batch)[:, None]
        return ~jnp.any(later & (indices[None, :] == indices[:, None]), axis=1)
    order = jnp.argsort(indices, stable=True)
    sorted_idx = indices[order]
    last_sorted = jnp.concatenate([sorted_idx[1:] != sorted_idx[:-1], jnp.ones((1,), bool)])
    return jnp.zeros((batch,), bool).at[order].set(last_sorted)


def _sequential_prefix(children: jax.Array) -> list[jax.Array]:
    """Inclusive prefix sums over the last axis, added strictly left to right.

    The order is what the search's guard relies on: ``prefix[k] = prefix[k-1] + c[k]``
    in float32, so ``prefix[k] > prefix[k-1]`` implies ``c[k] > 0``.
    """
    prefix = [children[..., 0]]
    for k in range(1, children.shape[-1]):
        prefix.append(prefix[-1] + children[..., k])
    return prefix


def make_sum_tree(capacity: int, fanout: int = 16, dtype=jnp.float32) -> SumTree:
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

    def rows(tree: jax.Array, starts: jax.Array) -> jax.Array:
        """``tree[starts[b] : starts[b] + fanout]`` for each b, ``[B, fanout]``.

        Every start is that of a stored node's children (the search never enters a
        padding node; an update visits only ancestors of real leaves), so the gather,
        like the level scatters, skips bounds handling: inside a ``lax.scan`` the
        clamping versions cost several times more.
        """
        return tree.at[starts[:, None] + row].get(mode="promise_in_bounds")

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
            children = rows(tree, offsets[level + 1] + pos * fanout)
            # Duplicate parents all write the same sum, so their order does not matter.
            tree = tree.at[offsets[level] + pos].set(
                _sequential_prefix(children)[-1], mode="promise_in_bounds"
            )
        return tree

    def find(tree: jax.Array, targets: jax.Array) -> jax.Array:
        """Prefix-sum search: for each target, the leaf ``i`` with
        ``sum(leaves[:i]) <= target < sum(leaves[:i + 1])``.

        In exact arithmetic this is ``searchsorted(cumsum(leaves), target, "right")``.
        In float32 a node's stored sum, the prefix sums of its children and the running
        remainder of the target disagree by rounding, so a plain descent can step into a
        child whose sum is 0 (a leaf of priority 0, a slot never written, the padding),
        most often for targets at or next to the total (stratified targets round up to
        it). The guard: at each level the descent takes the first child whose prefix
        sum exceeds the remainder, which has a positive sum because the prefix sums are
        added left to right; if there is none (the remainder overshoots), it takes the
        last child with a positive sum. From a root > 0 it therefore always ends on a
        leaf > 0; targets ``>= total`` return the last positive leaf. Only an all-zero
        tree returns a leaf of value 0 (slot 0).

        Args:
          tree: ``[size]``.
          targets: ``[B]`` in ``[0, total)``.

        Returns:
          ``[B]`` int32 leaf indices.
        """
        remainder = jnp.asarray(targets, tree.dtype)
        pos = jnp.zeros(remainder.shape, jnp.int32)
        for level in range(1, depth + 1):
            children = rows(tree, offsets[level] + pos * fanout)  # [B, fanout]
            prefix = jnp.stack(_sequential_prefix(children), axis=-1)
            below = jnp.sum(prefix <= remainder[:, None], axis=-1)  # children passed over
            # No positive child at all happens only in an all-zero tree; child 0 then
            # keeps the descent on stored nodes.
            last_positive = jnp.max(jnp.where(children > 0, row, 0), axis=-1)
            child = jnp.where(below < fanout, below, last_positive)
            before = jnp.max(jnp.where(row < child[:, None], prefix, 0.0), axis=-1)
            remainder = jnp.maximum(remainder - before, 0.0)
            pos = pos * fanout + child.astype(jnp.int32)
        return pos

    return SumTree(init, update, find, total, get, leaves, capacity, fanout, size, depth)
