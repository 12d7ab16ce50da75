"""A pixel run's buffer keeps its observations as 8-bit levels: every level round-trips
bit for bit in float32 and float64, both pixel environments' observations are levels,
the wrapped buffers (uniform with n-step returns, prioritized, with demonstrations)
sample exactly what the float buffers sample from four times the bytes, a pixel config's
train step stores levels, and it learns the same numbers as with float observations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from stepping import host_call

from ddpg_jax.config import Config
from ddpg_jax.pixel_format import FRAMES, SIZE
from ddpg_jax.replay import buffer as buffer_module
from ddpg_jax.replay.base import Transition
from ddpg_jax.replay.levels import level_table, to_levels, with_level_obs
from ddpg_jax.replay.prioritized import make_prioritized_buffer
from ddpg_jax.replay.uniform import make_uniform_buffer
from ddpg_jax.train_step import train_step_for

OBS = 12  # a small "frame" for the buffer tests


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_every_level_round_trips_bitwise(dtype):
    host = (np.arange(256, dtype=np.uint8).astype(np.float32) / 255.0).astype(dtype)  # envs.pixels' division
    with jax.enable_x64(dtype == "float64"):
        levels = np.asarray(to_levels(host))
        assert levels.dtype == np.uint8 and np.array_equal(levels, np.arange(256))
        back = np.asarray(level_table(dtype)[levels])
    assert back.dtype == np.dtype(dtype) and np.array_equal(back.view(np.uint8), host.view(np.uint8))


def test_both_pixel_environments_observe_levels():
    from ddpg_jax.envs import make_env, pixels_id
    from ddpg_jax.envs.pendulum_pixels_jax import make_pendulum_pixels_env

    env, _ = make_env(pixels_id("Pendulum-v1"))
    host = env.reset(seed=0)[0]
    host = np.concatenate([host, env.step(np.array([1.5], np.float32))[0]])
    device = make_pendulum_pixels_env()
    state, obs = device.reset(jax.random.PRNGKey(0))
    device_obs = np.concatenate([obs, device.step(state, jnp.array([-1.0]))[1]])
    for obs in (host, device_obs):
        assert obs.shape == (2 * SIZE * SIZE * FRAMES,) and len(np.unique(obs)) > 2
        assert np.array_equal(np.asarray(level_table(jnp.float32)[to_levels(obs)]), obs)


def transitions(count: int, seed: int = 0) -> Transition:
    rng = np.random.default_rng(seed)
    f = np.float32
    ends = (np.arange(count) % 7 == 6).astype(f)
    return Transition(rng.integers(0, 256, (count, OBS)).astype(f) / f(255),
                      rng.uniform(-1, 1, (count, 1)).astype(f), rng.normal(size=count).astype(f),
                      rng.integers(0, 256, (count, OBS)).astype(f) / f(255),
                      (np.arange(count) % 11 == 10).astype(f), ends)


BUFFERS = {
    "uniform n=3": lambda: make_uniform_buffer(40, n_step=3, gamma=0.9),
    "uniform with demos": lambda: make_uniform_buffer(40, n_step=2, gamma=0.9, demo_size=5),
    "prioritized n=2": lambda: make_prioritized_buffer(40, n_step=2, gamma=0.9, alpha=0.6, beta0=0.4),
}


@pytest.mark.parametrize("kind", list(BUFFERS))
def test_the_level_buffer_samples_what_the_float_buffer_samples(kind):
    plain = BUFFERS[kind]()
    levels = with_level_obs(BUFFERS[kind](), jnp.float32)
    items = transitions(60)
    example = jax.tree.map(lambda x: jnp.asarray(x[0]), items)
    states = [plain.init(example), levels.init(example)]
    if plain.demo_size:
        demos = jax.tree.map(lambda x: jnp.asarray(x[:5]), transitions(5, seed=1))
        states = [b.load_demos(s, demos) for b, s in zip((plain, levels), states, strict=True)]
    for i in range(60):
        item = jax.tree.map(lambda x: jnp.asarray(x[i]), items)  # noqa: B023 (used at once)
        states = [b.add(s, item) for b, s in zip((plain, levels), states, strict=True)]
    data = [s.ring.data if plain.prioritized else s.data for s in states]
    assert data[1].obs.dtype == jnp.uint8 and data[1].next_obs.dtype == jnp.uint8
    assert data[1].obs.nbytes * 4 == data[0].obs.nbytes
    for k in range(3):
        key = jax.random.PRNGKey(k)
        drawn = [b.sample(key, s, 16, step=k) for b, s in zip((plain, levels), states, strict=True)]
        for a, b in zip(jax.tree.leaves(drawn[0]), jax.tree.leaves(drawn[1]), strict=True):
            assert a.dtype == b.dtype and np.array_equal(np.asarray(a), np.asarray(b))
        if plain.prioritized:
            priorities = jnp.linspace(0.1, 2.0, 16)
            states = [b.set_priorities(s, d.indices, priorities)
                      for b, s, d in zip((plain, levels), states, drawn, strict=True)]


def test_a_pixel_run_stores_levels():
    config = Config(pixels=True, hidden_sizes=(16, 16), batch_size=4, buffer_size=8, learning_starts=4)
    state = train_step_for(config, SIZE * SIZE * FRAMES, 1).init(jax.random.PRNGKey(0))
    assert state.buffer.data.obs.dtype == jnp.uint8 and state.buffer.data.next_obs.dtype == jnp.uint8
    assert state.buffer.data.action.dtype == jnp.float32


@pytest.mark.slow
def test_a_pixel_train_step_learns_the_same_numbers_as_with_float_observations(monkeypatch):
    """8 steps, 4 updates of the CNN agent through ``train_step_for``: the parameters
    bitwise equal to those of the same step whose buffer keeps float32 observations."""
    config = Config(pixels=True, hidden_sizes=(16, 16), batch_size=4, buffer_size=32, learning_starts=4)
    obs_dim = SIZE * SIZE * FRAMES
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (9, obs_dim)).astype(np.float32) / np.float32(255)

    def train() -> tuple[list, str]:
        ts = train_step_for(config, obs_dim, 1)
        call = host_call(ts)
        step = jax.jit(call.step)
        state, action, _ = ts.first_action(ts.init(jax.random.PRNGKey(0)), frames[0])
        for t in range(8):
            packed = call.pack(frames[t], np.asarray(action), float(t % 3), frames[t + 1], False, False,
                               frames[t + 1])
            state, action, _ = step(state, packed)
        return jax.tree.leaves(state.agent), str(state.buffer.data.obs.dtype)

    leaves, stored = train()
    monkeypatch.setattr(buffer_module, "with_level_obs", lambda buffer, dtype: buffer)
    float_leaves, float_stored = train()
    assert (stored, float_stored) == ("uint8", "float32")
    assert all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in zip(leaves, float_leaves, strict=True))
