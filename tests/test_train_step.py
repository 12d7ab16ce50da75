import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.train_step import make_train_step

SMALL = dict(hidden_sizes=(16, 16), batch_size=8, buffer_size=64, learning_starts=8)


def _packed(ts, rng, terminated=0.0, truncated=0.0):
    o = rng.normal(size=3)
    return ts.pack(o, rng.uniform(-1, 1, 1), rng.normal(), rng.normal(size=3), terminated,
                   truncated, rng.normal(size=3))


def test_no_recompilation_after_first_step(caplog):
    cfg = Config(**{**SMALL, "learning_starts": 4}, warmup_steps=3)
    ts = make_train_step(cfg, 3, 1)
    step = jax.jit(ts.step, donate_argnums=0)
    state = ts.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    state, *_ = step(state, _packed(ts, rng))
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        caplog.clear()
        # Warm-up, learning start, episode ends of both kinds, buffer wrap-around.
        for t in range(100):
            state, action, losses = step(state, _packed(ts, rng, t % 17 == 0, t % 23 == 0))
        jax.block_until_ready(state)
    compiles = [r.getMessage() for r in caplog.records if "ompil" in r.getMessage()]
    assert compiles == []
    assert step._cache_size() == 1
    assert int(state.agent.step) == 101 - 4 + 1  # updates from the 4th transition on


def test_buffer_is_donated_not_copied():
    ts = make_train_step(Config(**SMALL), 3, 1)
    step = jax.jit(ts.step, donate_argnums=0)
    state = ts.init(jax.random.PRNGKey(0))
    old_obs = state.buffer.data.obs
    state, *_ = step(state, _packed(ts, np.random.default_rng(0)))
    assert old_obs.is_deleted()


@pytest.mark.parametrize("bootstrap", [True, False])
def test_truncation_switch_sets_stored_flag(bootstrap):
    ts = make_train_step(Config(**SMALL, bootstrap_on_truncation=bootstrap), 3, 1)
    step = jax.jit(ts.step)
    rng = np.random.default_rng(0)
    state = ts.init(jax.random.PRNGKey(0))
    state, *_ = step(state, _packed(ts, rng, terminated=0.0, truncated=1.0))
    state, *_ = step(state, _packed(ts, rng, terminated=1.0, truncated=0.0))
    state, *_ = step(state, _packed(ts, rng, terminated=0.0, truncated=0.0))
    stored = np.asarray(state.buffer.data.terminated[:3])
    np.testing.assert_array_equal(stored, [0.0 if bootstrap else 1.0, 1.0, 0.0])


def test_updates_start_at_learning_starts():
    ts = make_train_step(Config(**{**SMALL, "learning_starts": 10}), 3, 1)
    step = jax.jit(ts.step)
    rng = np.random.default_rng(0)
    state = ts.init(jax.random.PRNGKey(0))
    counts = []
    for _ in range(12):
        state, _, losses = step(state, _packed(ts, rng))
        counts.append(int(state.agent.step))
    assert counts == [0] * 9 + [1, 2, 3]
    assert float(losses.critic_loss) > 0


def test_noise_resets_at_episode_start():
    ts = make_train_step(Config(**SMALL), 3, 1)
    step = jax.jit(ts.step)
    rng = np.random.default_rng(0)
    packed_end = _packed(ts, rng, truncated=1.0)
    packed_mid = _packed(ts, rng)
    state = ts.init(jax.random.PRNGKey(0))
    far = state._replace(noise=jnp.full_like(state.noise, 5.0))
    # At an episode end the next action uses freshly reset noise: history is forgotten.
    _, a1, _ = step(state, packed_end)
    _, a2, _ = step(far, packed_end)
    np.testing.assert_array_equal(a1, a2)
    _, a3, _ = step(state, packed_mid)
    _, a4, _ = step(far, packed_mid)
    assert not np.array_equal(a3, a4)


def test_warmup_actions_are_uniform_then_policy():
    cfg = Config(**{**SMALL, "learning_starts": 64}, warmup_steps=400, noise="gaussian", noise_scale=1e-6)
    ts = make_train_step(cfg, 3, 1)
    step = jax.jit(ts.step)
    state = ts.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    fixed = ts.pack(np.zeros(3), np.zeros(1), 0.0, np.zeros(3), 0.0, 0.0, np.ones(3))
    actions = []
    for _ in range(420):
        state, a, _ = step(state, fixed)
        actions.append(float(a[0]))
    warm = np.array(actions[:399])
    assert np.all(np.abs(warm) <= 1.0)
    assert warm.std() == pytest.approx(1 / np.sqrt(3), rel=0.1)  # U(-1, 1)
    policy = ts.agent.act(state.agent.actor_params, jnp.ones(3))
    np.testing.assert_allclose(actions[-1], np.clip(policy, -1, 1)[0], atol=1e-5)
    del rng


@pytest.mark.slow
def test_jitted_init_equals_eager_init():
    # The loop jits the init (one compile instead of hundreds of eager ops); the state,
    # and so every number of a run, must be the same bit for bit.
    config = Config(buffer="prioritized", n_step=3, noise="gaussian", hidden_sizes=(64, 32))
    ts = make_train_step(config, 3, 1)
    key = jax.random.PRNGKey(7)
    eager, jitted = jax.tree.leaves(ts.init(key)), jax.tree.leaves(jax.jit(ts.init)(key))
    assert len(eager) == len(jitted)
    for a, b in zip(eager, jitted):
        assert a.dtype == b.dtype and np.array_equal(np.asarray(a), np.asarray(b))
