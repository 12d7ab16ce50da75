import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ddpg_jax.replay import Transition, make_uniform_buffer
from ddpg_jax.replay.ring import make_ring_buffer


def _item(i):
    return {"id": jnp.asarray(i, jnp.int32), "x": jnp.full((2,), float(i), jnp.float32)}


def _transition(i):
    """A one-step transition whose obs carries its id."""
    z = jnp.zeros((), jnp.float32)
    return Transition(jnp.full((1,), float(i)), jnp.zeros(1), z, jnp.zeros(1), z, z)


@functools.cache
def _compiled(capacity: int):
    """One uniform buffer and its jitted functions per capacity, shared by the examples
    (so each capacity compiles once)."""
    buf = make_uniform_buffer(capacity)
    return buf, jax.jit(buf.add, donate_argnums=0), jax.jit(buf.sample, static_argnums=2)


@given(capacity=st.integers(1, 12), n_adds=st.integers(1, 40), seed=st.integers(0, 2**16))
@pytest.mark.slow
def test_contents_wrap_and_sampling_only_written(capacity, n_adds, seed):
    buf, add, sample_fn = _compiled(capacity)
    state = buf.init(_transition(0))
    model = []  # the last `capacity` ids, oldest first
    for i in range(1, n_adds + 1):
        state = add(state, _transition(i))
        model = (model + [i])[-capacity:]
    assert int(state.size) == len(model)
    assert int(state.insert_pos) == n_adds % capacity
    filled = np.asarray(state.data.obs[:, 0])[: int(state.size)]
    assert sorted(filled.astype(int).tolist()) == model  # exactly the newest items, wrapped in place
    sample = sample_fn(jax.random.PRNGKey(seed), state, 64, 0)
    ids = np.asarray(sample.experience.obs[:, 0]).astype(int)
    assert set(ids.tolist()) <= set(model)  # never an unwritten (id 0) or overwritten slot
    np.testing.assert_array_equal(np.asarray(state.data.obs[:, 0])[np.asarray(sample.indices)], ids)
    np.testing.assert_array_equal(sample.weights, 1.0)


def test_ring_holds_any_pytree():
    ring = make_ring_buffer(3)
    state = ring.init(_item(0))
    for i in range(1, 5):
        state = ring.add(state, _item(i))
    np.testing.assert_array_equal(np.asarray(state.data["id"]), [4, 2, 3])
    np.testing.assert_array_equal(np.asarray(state.data["x"])[:, 1], [4.0, 2.0, 3.0])
    assert int(state.size) == 3 and int(state.insert_pos) == 1


def test_sampling_is_uniform_over_filled_part():
    buf = make_uniform_buffer(1000)
    state = buf.init(_transition(0))
    for i in range(1, 11):
        state = buf.add(state, _transition(i))
    ids = np.asarray(buf.sample(jax.random.PRNGKey(0), state, 50_000, 0).experience.obs[:, 0]).astype(int)
    counts = np.bincount(ids, minlength=11)
    assert counts[0] == 0
    np.testing.assert_allclose(counts[1:] / ids.size, 0.1, atol=0.006)


def test_sample_cost_does_not_scan_capacity():
    # The sampled indices come from randint over [0, size): nothing in the jaxpr of
    # `sample` has the capacity as a reduced or scanned axis.
    buf = make_uniform_buffer(100_000)
    state = buf.init(_transition(0))
    jaxpr = jax.make_jaxpr(lambda k, s: buf.sample(k, s, 8, 0))(jax.random.PRNGKey(0), state)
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
