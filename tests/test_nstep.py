"""n-step returns against a brute-force numpy computation over the chronological stream.

Random streams mix terminated and truncated episode ends and are written into a small
ring, unfilled, exactly full, and wrapped several times. For every stored slot the
brute force walks the stream forward from that step: up to n rewards, stopping after an
episode end; the item is ready when it has n steps or hit an end.

Covers: ddpg_jax/replay/__init__.py, ddpg_jax/replay/base.py, ddpg_jax/replay/buffer.py
Covers: ddpg_jax/replay/uniform.py
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.replay import nstep
from ddpg_jax.replay.base import Transition
from ddpg_jax.replay.prioritized import make_prioritized_buffer
from ddpg_jax.replay.sum_tree import make_sum_tree
from ddpg_jax.replay.uniform import make_uniform_buffer

GAMMA = 0.97
CAPACITY = 13


def stream(seed: int, count: int):
    rng = np.random.default_rng(seed)
    end = rng.uniform(size=count) < 0.2
    terminated = end & (rng.uniform(size=count) < 0.5)  # the other ends are truncations
    t = np.arange(count, dtype=np.float32)
    return dict(
        obs=np.stack([t, -t], 1),
        action=(t[:, None] / 100).astype(np.float32),
        reward=rng.normal(size=count).astype(np.float32),
        next_obs=np.stack([t + 1000, -t], 1).astype(np.float32),  # which step's s' was used
        terminated=terminated.astype(np.float32),
        episode_end=end.astype(np.float32),
    )


def brute(data, t: int, count: int, n: int):
    """(ready, return, discount, next_obs, steps) of the window from stream step t."""
    ret, m = 0.0, 0
    for k in range(n):
        if t + k >= count:  # the stream stops before the window completes
            break
        ret += GAMMA**k * float(data["reward"][t + k])
        m += 1
        if data["episode_end"][t + k]:
            break
    last = t + m - 1
    ready = m == n or bool(data["episode_end"][last])
    discount = GAMMA**m * (1.0 - float(data["terminated"][last]))
    return ready, ret, discount, data["next_obs"][last], m


def slot_steps(count: int) -> dict[int, int]:
    """Stream step held by each filled slot."""
    return {t % CAPACITY: t for t in range(max(0, count - CAPACITY), count)}


@functools.cache
def adder(kind: str, n: int):
    buf = (make_uniform_buffer(CAPACITY, n, GAMMA) if kind == "uniform"
           else make_prioritized_buffer(CAPACITY, n, GAMMA, alpha=1.0))

    def add_all(state, xs):
        return jax.lax.scan(lambda s, x: (buf.add(s, x), None), state, xs)[0]

    return buf, jax.jit(add_all)


@functools.cache
def assembler(n: int):
    return jax.jit(functools.partial(nstep.assemble, n_step=n, powers=nstep.discount_powers(GAMMA, n)))


def example() -> Transition:
    z = jnp.zeros((), jnp.float32)
    return Transition(jnp.zeros(2), jnp.zeros(1), z, jnp.zeros(2), z, z)


def fill(kind: str, n: int, data, count: int):
    buf, add_all = adder(kind, n)
    state = buf.init(example())
    return buf, add_all(state, Transition(**{k: jnp.asarray(v[:count]) for k, v in data.items()}))


@pytest.mark.parametrize("n", [1, 3, 5])
@pytest.mark.parametrize("count", [7, 13, 50])  # unfilled, exactly full, wrapped
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_windows_match_brute_force(n, count, seed):
    data = stream(seed, count)
    buf, state = fill("uniform", n, data, count)
    steps = slot_steps(count)
    slots = np.asarray(sorted(steps), np.int32)
    got = assembler(n)(state.data, jnp.asarray(slots), state.insert_pos, state.size)
    ready = []
    for row, s in enumerate(slots):
        is_ready, ret, disc, nxt, _ = brute(data, steps[s], count, n)
        ready.append(is_ready)
        # Not-ready windows are never sampled; assembled anyway, they stop at the head.
        np.testing.assert_allclose(float(got.reward[row]), ret, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(got.discount[row]), disc, rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(got.next_obs[row]), nxt)
        np.testing.assert_array_equal(np.asarray(got.obs[row]), data["obs"][steps[s]])
        np.testing.assert_array_equal(np.asarray(got.action[row]), data["action"][steps[s]])
    assert int(buf.num_ready(state)) == sum(ready)
    if n == 1:
        assert all(ready)
    # Not ready: only the newest n-1 items whose windows run into the head.
    not_ready = [steps[s] for s, r in zip(slots, ready, strict=True) if not r]
    assert all(t >= count - (n - 1) for t in not_ready)


@pytest.mark.parametrize("kind", ["uniform", "prioritized"])
@pytest.mark.parametrize("n", [1, 3, 5])
@pytest.mark.slow
def test_samples_are_ready_items_with_brute_force_targets(kind, n):
    count = 50
    data = stream(11, count)
    buf, state = fill(kind, n, data, count)
    steps = slot_steps(count)
    ready = {s for s, t in steps.items() if brute(data, t, count, n)[0]}
    out = jax.jit(buf.sample, static_argnums=2)(jax.random.PRNGKey(n), state, 4096, 0)
    idx = np.asarray(out.indices)
    assert set(idx.tolist()) == ready  # every ready item is drawn, nothing else
    for row in range(0, 4096, 97):
        _, ret, disc, nxt, _ = brute(data, steps[int(idx[row])], count, n)
        np.testing.assert_allclose(float(out.experience.reward[row]), ret, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(out.experience.discount[row]), disc, rtol=1e-6)
        np.testing.assert_array_equal(np.asarray(out.experience.next_obs[row]), nxt)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_prioritized_leaves_follow_readiness_step_by_step(n):
    """After every add: ready items hold the (initial) max priority, the others 0."""
    count = 40
    data = stream(5, count)
    buf, _ = adder("prioritized", n)
    add_one = jax.jit(buf.add)
    leaves_of = make_sum_tree(CAPACITY).leaves
    state = buf.init(example())
    for c in range(1, count + 1):
        item = Transition(**{k: jnp.asarray(v[c - 1]) for k, v in data.items()})
        state = add_one(state, item)
        steps = slot_steps(c)
        expected = np.zeros(CAPACITY)
        for s, t in steps.items():
            expected[s] = float(brute(data, t, c, n)[0])
        np.testing.assert_array_equal(np.asarray(leaves_of(state.tree)), expected)


def test_item_becomes_ready_at_max_priority_once_its_window_completes():
    buf = make_prioritized_buffer(10, n_step=3, alpha=0.5)
    data = {k: v for k, v in stream(0, 6).items()}
    data["episode_end"][:] = 0.0
    data["episode_end"][5] = 1.0
    state = buf.init(example())
    add = jax.jit(buf.add)
    leaves_of = make_sum_tree(10).leaves
    for c in range(3):
        state = add(state, Transition(**{k: jnp.asarray(v[c]) for k, v in data.items()}))
    state = jax.jit(buf.set_priorities)(state, jnp.array([0]), jnp.array([9.0]))
    np.testing.assert_allclose(np.asarray(leaves_of(state.tree))[:3], [3.0, 0.0, 0.0])
    for c in range(3, 6):
        state = add(state, Transition(**{k: jnp.asarray(v[c]) for k, v in data.items()}))
    # Item 1, 2 completed by length, items 3, 4, 5 by the episode end: all at 9^0.5.
    np.testing.assert_allclose(np.asarray(leaves_of(state.tree))[:6], [3.0] * 6)


def test_n1_equals_the_one_step_path_exactly():
    """n = 1: same draws as the plain ring buffer, transition as stored, discount γ(1 - d)."""
    count = 50
    data = stream(3, count)
    buf, state = fill("uniform", 1, data, count)
    key = jax.random.PRNGKey(42)
    ours = jax.jit(buf.sample, static_argnums=2)(key, state, 256)
    # The plain one-step draw: uniform slots among the filled ones, the items as stored.
    plain_idx = np.asarray(jax.random.randint(key, (256,), 0, state.size))
    np.testing.assert_array_equal(np.asarray(ours.indices), plain_idx)
    e, p = ours.experience, jax.tree.map(lambda x: np.asarray(x)[plain_idx], state.data)
    for name in ("obs", "action", "reward", "next_obs"):
        np.testing.assert_array_equal(np.asarray(getattr(e, name)), getattr(p, name))
    one_step = jax.jit(lambda t: GAMMA * (1.0 - t))(p.terminated)  # what train_step used
    np.testing.assert_array_equal(np.asarray(e.discount), np.asarray(one_step))
    np.testing.assert_array_equal(np.asarray(ours.weights), np.ones(256, np.float32))

    pbuf, pstate = fill("prioritized", 1, data, count)
    out = jax.jit(pbuf.sample, static_argnums=2)(key, pstate, 256)
    idx = np.asarray(out.indices)
    d = state.data
    np.testing.assert_array_equal(np.asarray(out.experience.reward), np.asarray(d.reward)[idx])
    np.testing.assert_array_equal(
        np.asarray(out.experience.discount), np.asarray(one_step_of(d.terminated))[idx]
    )


@jax.jit
def one_step_of(terminated):
    return GAMMA * (1.0 - terminated)


def test_n_step_must_fit_the_buffer():
    with pytest.raises(ValueError, match="n_step=0 is invalid"):
        make_uniform_buffer(10, 0)
    with pytest.raises(ValueError, match="n_step=11 is larger than the capacity 10"):
        make_uniform_buffer(10, 11)
