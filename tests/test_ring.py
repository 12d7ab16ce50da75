import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ddpg_jax.replay.ring import make_ring_buffer


def _item(i):
    return {"id": jnp.asarray(i, jnp.int32), "x": jnp.full((2,), float(i), jnp.float32)}


@functools.cache
def _compiled(capacity: int):
    """One buffer and its jitted functions per capacity, shared by the examples (so each
    capacity compiles once)."""
    buf = make_ring_buffer(capacity)
    return buf, jax.jit(buf.add, donate_argnums=0), jax.jit(buf.sample, static_argnums=2)


@given(capacity=st.integers(1, 12), n_adds=st.integers(1, 40), seed=st.integers(0, 2**16))
@pytest.mark.slow
def test_contents_wrap_and_sampling_only_written(capacity, n_adds, seed):
    buf, add, sample_fn = _compiled(capacity)
    state = buf.init(_item(0))
    model = []  # the last `capacity` ids, oldest first
    for i in range(1, n_adds + 1):
        state = add(state, _item(i))
        model = (model + [i])[-capacity:]
    assert int(state.size) == len(model)
    assert int(state.insert_pos) == n_adds % capacity
    filled = np.asarray(state.data["id"])[: int(state.size)]
    assert sorted(filled.tolist()) == model  # exactly the newest items, wrapped in place
    sample = sample_fn(jax.random.PRNGKey(seed), state, 64)
    ids = np.asarray(sample.experience["id"])
    assert set(ids.tolist()) <= set(model)  # never an unwritten (id 0) or overwritten slot
    np.testing.assert_array_equal(np.asarray(sample.experience["x"])[:, 0], ids)
    np.testing.assert_array_equal(sample.weights, 1.0)


def test_sampling_is_uniform_over_filled_part():
    buf = make_ring_buffer(1000)
    state = buf.init(_item(0))
    for i in range(1, 11):
        state = buf.add(state, _item(i))
    ids = np.asarray(buf.sample(jax.random.PRNGKey(0), state, 50_000).experience["id"])
    counts = np.bincount(ids, minlength=11)
    assert counts[0] == 0
    np.testing.assert_allclose(counts[1:] / ids.size, 0.1, atol=0.006)


def test_sample_cost_does_not_scan_capacity():
    # The sampled indices come from randint over [0, size): nothing in the jaxpr of
    # `sample` has the capacity as a reduced or scanned axis.
    buf = make_ring_buffer(100_000)
    state = buf.init(_item(0))
    jaxpr = jax.make_jaxpr(lambda k, s: buf.sample(k, s, 8))(jax.random.PRNGKey(0), state)
    prims = {eqn.primitive.name for eqn in jaxpr.jaxpr.eqns}
    assert not prims & {"reduce_sum", "cumsum", "scan", "while", "sort"}


def test_add_is_in_place_when_donated():
    buf = make_ring_buffer(100_000)
    state = buf.init(_item(0))
    add = jax.jit(buf.add, donate_argnums=0)
    old = state.data["x"]
    state = add(state, _item(1))
    assert old.is_deleted()  # the donated buffer was reused, not copied


def test_rejects_bad_capacity():
    with pytest.raises(ValueError, match="capacity=0"):
        make_ring_buffer(0)
