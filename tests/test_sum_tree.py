"""Sum tree: invariants under random operation sequences, against a numpy model.

Leaf values are small integers, so every partial sum is exact in float32 and the tree's
answers must equal a brute-force ``cumsum`` / ``searchsorted`` exactly. The rounding
guard is tested separately, on float trees built to expose it.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ddpg_jax.replay.sum_tree import last_writer, layout, make_sum_tree

SHAPES = [(1, 2), (9, 2), (37, 2), (8, 8), (37, 3), (70, 8), (300, 16)]
SET_BATCH = 6
FIND_BATCH = 5


@functools.cache
def fns(capacity: int, fanout: int):
    """The tree functions and their jitted versions (compiled once per shape)."""
    tree = make_sum_tree(capacity, fanout)
    return tree, jax.jit(tree.update), jax.jit(tree.find)


def check_structure(tree_fns, tree: np.ndarray) -> None:
    """Every stored node equals the sum of its children (exact for integer leaves)."""
    sizes, offsets = layout(tree_fns.capacity, tree_fns.fanout)
    k = tree_fns.fanout
    for level in range(len(sizes) - 1):
        children = tree[offsets[level + 1] : offsets[level + 1] + sizes[level + 1]]
        sums = children.reshape(-1, k).sum(axis=1)
        stored = tree[offsets[level] : offsets[level] + sums.shape[0]]
        np.testing.assert_array_equal(stored, sums)


def brute_find(leaf_values: np.ndarray, targets: np.ndarray) -> np.ndarray:
    return np.searchsorted(np.cumsum(leaf_values.astype(np.float64)), targets, side="right")


op = st.one_of(
    st.tuples(
        st.just("set"),
        st.lists(st.integers(0, 299), min_size=SET_BATCH, max_size=SET_BATCH),
        st.lists(st.integers(0, 20), min_size=SET_BATCH, max_size=SET_BATCH),
    ),
    st.tuples(
        st.just("find"),
        st.lists(st.floats(0.0, 1.0, exclude_max=True, width=32), min_size=FIND_BATCH,
                 max_size=FIND_BATCH),
        st.just(None),
    ),
)


@given(shape=st.sampled_from(SHAPES), ops=st.lists(op, min_size=1, max_size=8))
@pytest.mark.slow
def test_random_operation_sequences_match_numpy(shape, ops):
    capacity, fanout = shape
    tree_fns, update, find = fns(capacity, fanout)
    model = np.zeros(capacity, np.float32)
    tree = tree_fns.init()
    for kind, a, b in ops:
        if kind == "set":
            idx = np.asarray(a, np.int32) % capacity  # duplicates are common here
            vals = np.asarray(b, np.float32)
            for i, v in zip(idx, vals, strict=True):  # sequential semantics: last wins
                model[i] = v
            tree = update(tree, idx, vals)
        else:
            total = float(model.sum())
            if total == 0:
                continue
            targets = (np.asarray(a, np.float32) * np.float32(total)).astype(np.float32)
            np.testing.assert_array_equal(np.asarray(find(tree, targets)), brute_find(model, targets))
        tree_np = np.asarray(tree)
        np.testing.assert_array_equal(np.asarray(tree_fns.leaves(tree_np)), model)
        assert tree_np[0] == model.sum()  # the root is the sum of the leaves
        check_structure(tree_fns, tree_np)


@pytest.mark.slow
def test_eager_equals_jit():
    tree_fns, update, find = fns(37, 8)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, 37, SET_BATCH).astype(np.int32)
    vals = rng.uniform(0, 3, SET_BATCH).astype(np.float32)
    eager = tree_fns.update(tree_fns.init(), idx, vals)
    jitted = update(tree_fns.init(), idx, vals)
    np.testing.assert_array_equal(np.asarray(eager), np.asarray(jitted))
    targets = (rng.uniform(0, 1, FIND_BATCH) * float(eager[0])).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(tree_fns.find(eager, targets)), np.asarray(find(jitted, targets)))


@given(
    shape=st.sampled_from(SHAPES),
    idx=st.lists(st.integers(0, 299), min_size=SET_BATCH, max_size=SET_BATCH),
    vals=st.lists(st.integers(0, 20), min_size=SET_BATCH, max_size=SET_BATCH),
)
def test_batched_update_equals_sequential_updates(shape, idx, vals):
    """Duplicates included: one batched write == a loop of single writes, node for node."""
    capacity, fanout = shape
    tree_fns, update, _ = fns(capacity, fanout)
    idx = np.asarray(idx, np.int32) % capacity
    vals = np.asarray(vals, np.float32)
    start = update(tree_fns.init(), np.arange(SET_BATCH, dtype=np.int32) % capacity,
                   np.full(SET_BATCH, 3.0, np.float32))
    batched = update(start, idx, vals)
    sequential = start
    for i, v in zip(idx, vals, strict=True):
        sequential = update(sequential, np.full(SET_BATCH, i, np.int32), np.full(SET_BATCH, v))
    np.testing.assert_array_equal(np.asarray(batched), np.asarray(sequential))


def test_duplicates_last_write_wins_golden():
    """How duplicates are handled: the last occurrence in the batch wins."""
    tree_fns, update, _ = fns(4, 2)
    tree = update(tree_fns.init(), jnp.array([2, 0, 2, 2]), jnp.array([5.0, 1.0, 7.0, 9.0]))
    np.testing.assert_array_equal(np.asarray(tree_fns.leaves(tree)), [1.0, 0.0, 9.0, 0.0])
    assert float(tree_fns.total(tree)) == 10.0
    np.testing.assert_array_equal(
        np.asarray(last_writer(jnp.array([2, 0, 2, 2, 1, 0]))), [False, False, False, True, True, True]
    )


def test_out_of_range_indices_are_skipped():
    tree_fns, update, _ = fns(10, 8)
    tree = update(tree_fns.init(), jnp.arange(10), jnp.arange(1.0, 11.0))
    again = update(tree, jnp.array([-1, 10, 3, -1]), jnp.array([100.0, 100.0, 0.5, 100.0]))
    expected = np.arange(1.0, 11.0)
    expected[3] = 0.5
    np.testing.assert_array_equal(np.asarray(tree_fns.leaves(again)), expected)
    check_structure(tree_fns, np.asarray(again))


def naive_find(tree: np.ndarray, target: float, capacity: int, fanout: int):
    """The textbook descent without the guard (None: it walked off the stored nodes)."""
    sizes, offsets = layout(capacity, fanout)
    pos, t = 0, np.float32(target)
    for level in range(1, len(sizes)):
        if pos * fanout >= sizes[level]:
            return None
        children = tree[offsets[level] + pos * fanout : offsets[level] + (pos + 1) * fanout]
        c = 0
        while c < fanout - 1 and t >= children[c]:
            t = np.float32(t - children[c])
            c += 1
        pos = pos * fanout + c
    return pos


@pytest.mark.parametrize("fanout", [2, 16])
def test_rounding_guard_never_lands_on_zero_or_unwritten_slot(fanout):
    """Float32 trees with zero-priority and unwritten slots, probed with the targets that
    stratified sampling produces for u just below 1, and with the total itself: the
    unguarded descent lands on a zero or unwritten slot for some of them; ours never."""
    rng = np.random.default_rng(1234)
    capacity, batch = 150, 128
    tree_fns, update, find = fns(capacity, fanout)
    leaf0 = layout(capacity, fanout)[1][-1]
    u = np.float32(1.0) - np.float32(2.0**-24)  # the largest float32 below 1
    naive_misses = 0
    for _ in range(40):
        written = int(rng.integers(1, capacity + 1))
        values = (rng.uniform(0, 1, capacity) ** 3 * 10.0 ** rng.integers(-3, 4)).astype(np.float32)
        values[rng.uniform(size=capacity) < 0.3] = 0.0  # priorities set to 0
        values[written:] = 0.0  # slots never written
        if values.sum() == 0:
            continue
        tree = update(tree_fns.init(), np.arange(capacity, dtype=np.int32), values)
        tree_np = np.asarray(tree)
        total = tree_np[0]
        stratified = (np.arange(batch, dtype=np.float32) + u) * (total / np.float32(batch))
        targets = np.concatenate([stratified, [np.nextafter(total, np.float32(0)), total, 2 * total]])
        targets = targets.astype(np.float32)
        found = np.asarray(find(tree, targets))
        assert (tree_np[leaf0 + found] > 0).all()
        for t in targets:
            i = naive_find(tree_np, t, capacity, fanout)
            naive_misses += i is None or i >= capacity or tree_np[leaf0 + i] <= 0
    assert naive_misses > 0  # the hazard is real for these inputs


def test_all_zero_tree_returns_slot_zero():
    tree_fns, _, find = fns(37, 8)
    np.testing.assert_array_equal(np.asarray(find(tree_fns.init(), jnp.array([0.0, 1.0]))), [0, 0])


@pytest.mark.parametrize("capacity, fanout, expected", [
    (0, 8, "capacity=0"), (10, 1, "fanout=1"), (2.5, 8, "capacity=2.5"),
])
def test_invalid_arguments_raise(capacity, fanout, expected):
    with pytest.raises(ValueError, match=expected):
        make_sum_tree(capacity, fanout)


def test_layout_is_compact():
    sizes, offsets = layout(100_000, 8)
    assert sizes[-1] == 100_000 and offsets[-1] + sizes[-1] < 100_000 * 8 / 7 + 8 * len(sizes)
    assert all(s % 8 == 0 for s in sizes)
