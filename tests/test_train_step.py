import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from stepping import host_call

from ddpg_jax.config import Config
from ddpg_jax.train_step import (
    RUNS_AXIS,
    EnvTransition,
    host_transition,
    jit_train_step,
    shared_over_runs,
    train_step_for,
)

SMALL = dict(hidden_sizes=(16, 16), batch_size=8, buffer_size=64, learning_starts=8)


def _parts(cfg):
    """The train step and its host adapter."""
    ts = train_step_for(cfg, 3, 1)
    return ts, host_call(ts)


def _packed(host, rng, terminated=0.0, truncated=0.0):
    o = rng.normal(size=3)
    return host.pack(o, rng.uniform(-1, 1, 1), rng.normal(), rng.normal(size=3), terminated,
                     truncated, rng.normal(size=3))


def test_no_recompilation_after_first_step(caplog):
    """The step the host loop jits (``jit_train_step``), called as the loop calls it (the
    state from the jitted init and first action, then ``host_transition`` of the
    environment's Python floats and bools), compiles once: nothing recompiles through the
    warm-up, the start of learning, episode ends of both kinds and the buffer's wrap."""
    cfg = Config(**{**SMALL, "learning_starts": 4}, warmup_steps=3)
    ts = train_step_for(cfg, 3, 1)
    step = jit_train_step(ts)
    rng = np.random.default_rng(0)
    state = jax.jit(ts.init)(jax.random.PRNGKey(0))
    state, action, _ = jax.jit(ts.first_action, donate_argnums=0)(state, rng.normal(size=3))

    def env_step(state, action, t):
        obs, next_obs = rng.normal(size=3), rng.normal(size=3)
        terminated, truncated = t % 17 == 16, t % 23 == 22
        policy_obs = rng.normal(size=3) if terminated or truncated else next_obs
        transition = host_transition(obs, np.asarray(action), float(rng.normal()), next_obs,
                                     terminated, truncated)
        return step(state, transition, np.asarray(policy_obs, np.float32))

    state, action, _ = env_step(state, action, 0)
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        caplog.clear()
        for t in range(1, 101):
            state, action, info = env_step(state, action, t)
        jax.block_until_ready(state)
    compiles = [r.getMessage() for r in caplog.records if "ompil" in r.getMessage()]
    assert compiles == []
    assert step._cache_size() == 1
    assert int(state.agent.step) == 101 - 4 + 1  # updates from the 4th transition on
    assert int(state.env_steps) == 101


def test_buffer_is_donated_not_copied():
    ts, host = _parts(Config(**SMALL))
    step = jit_train_step(ts)  # as the host loop jits it
    state = ts.init(jax.random.PRNGKey(0))
    old_obs = state.buffer.data.obs
    state, *_ = step(state, *_packed(host, np.random.default_rng(0)))
    assert old_obs.is_deleted()


@pytest.mark.parametrize("bootstrap", [True, False])
def test_truncation_switch_sets_stored_flag(bootstrap):
    ts, host = _parts(Config(**SMALL, bootstrap_on_truncation=bootstrap))
    step = jax.jit(host.step)
    rng = np.random.default_rng(0)
    state = ts.init(jax.random.PRNGKey(0))
    state, *_ = step(state, _packed(host, rng, terminated=0.0, truncated=1.0))
    state, *_ = step(state, _packed(host, rng, terminated=1.0, truncated=0.0))
    state, *_ = step(state, _packed(host, rng, terminated=0.0, truncated=0.0))
    stored = np.asarray(state.buffer.data.terminated[:3])
    np.testing.assert_array_equal(stored, [0.0 if bootstrap else 1.0, 1.0, 0.0])


def test_updates_start_at_learning_starts():
    ts, host = _parts(Config(**{**SMALL, "learning_starts": 10}))
    step = jax.jit(host.step)
    rng = np.random.default_rng(0)
    state = ts.init(jax.random.PRNGKey(0))
    counts, slots = [], []
    for _ in range(12):
        state, _, info = step(state, _packed(host, rng))
        counts.append(int(state.agent.step))
        slots.append(np.asarray(info.indices))
    assert counts == [0] * 9 + [1, 2, 3]
    assert float(info.critic_loss) > 0
    # StepInfo names the slots of each update (-1 where none ran), all written ones.
    assert all((s == -1).all() for s in slots[:9])
    assert all(((0 <= s) & (s < t + 10)).all() for t, s in enumerate(slots[9:]))


def test_noise_resets_at_episode_start():
    ts, host = _parts(Config(**SMALL))
    step = jax.jit(host.step)
    rng = np.random.default_rng(0)
    packed_end = _packed(host, rng, truncated=1.0)
    packed_mid = _packed(host, rng)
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
    ts, host = _parts(cfg)
    step = jax.jit(host.step)
    state = ts.init(jax.random.PRNGKey(0))
    fixed = host.pack(np.zeros(3), np.zeros(1), 0.0, np.zeros(3), 0.0, 0.0, np.ones(3))
    actions = []
    for _ in range(420):
        state, a, _ = step(state, fixed)
        actions.append(float(a[0]))
    warm = np.array(actions[:399])
    assert np.all(np.abs(warm) <= 1.0)
    assert warm.std() == pytest.approx(1 / np.sqrt(3), rel=0.1)  # U(-1, 1)
    policy = ts.agent.act(state.agent.actor_params, jnp.ones(3))
    np.testing.assert_allclose(actions[-1], np.clip(policy, -1, 1)[0], atol=1e-5)


def test_noise_decays_linearly_to_its_final_fraction():
    # Gaussian noise of σ 0.5 falls to a quarter of its size over 200 env steps: measured
    # as |action - policy| against the same draws without the decay. Updates never start.
    def deviations(**decay):
        cfg = Config(**{**SMALL, "buffer_size": 1000, "learning_starts": 1000}, noise="gaussian",
                     noise_scale=0.5, **decay)
        ts, host = _parts(cfg)
        step = jax.jit(host.step)
        state = ts.init(jax.random.PRNGKey(0))
        fixed = host.pack(np.zeros(3), np.zeros(1), 0.0, np.zeros(3), 0.0, 0.0, np.full(3, 0.1))
        policy = float(ts.agent.act(state.agent.actor_params, jnp.full(3, 0.1))[0])
        out = []
        for _ in range(300):
            state, a, _ = step(state, fixed)
            out.append(float(a[0]) - policy)
        return np.array(out)

    plain = deviations()
    decayed = deviations(noise_decay_steps=200, noise_final_fraction=0.25)
    keep = np.abs(plain) < 0.5  # unclipped draws only: a clipped one is not scaled
    ratio = decayed[keep] / plain[keep]
    steps = np.arange(1, 301)[keep]  # the k-th step's action is taken at env_steps = k
    expected = 0.25 + 0.75 * np.clip(1 - steps / 200, 0, 1)
    np.testing.assert_allclose(ratio, expected, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="noise_final_fraction=1.5 is invalid"):
        Config(noise_final_fraction=1.5)


def _transitions(rng, count):
    """``count`` random environment steps as a stacked ``EnvTransition`` and policy obs."""
    ends = rng.random(count) < 0.1
    return EnvTransition(
        obs=rng.normal(size=(count, 3)).astype(np.float32),
        action=rng.uniform(-1, 1, (count, 1)).astype(np.float32),
        reward=rng.normal(size=count).astype(np.float32),
        next_obs=rng.normal(size=(count, 3)).astype(np.float32),
        terminated=(ends & (rng.random(count) < 0.5)).astype(np.float32),
        truncated=ends.astype(np.float32),
    ), rng.normal(size=(count, 3)).astype(np.float32)


@pytest.mark.parametrize("buffer", ["uniform", "prioritized"])
def test_pytree_step_equals_host_step_and_scans(buffer):
    """The jitted step called from the host (numpy arrays, one call per step) and a
    lax.scan over the same step give the same states and actions, bit for bit: the step
    can be a scan body."""
    ts, host = _parts(Config(**SMALL, buffer=buffer, n_step=2))
    rng = np.random.default_rng(3)
    xs, policy = _transitions(rng, 30)
    state0 = jax.jit(ts.init)(jax.random.PRNGKey(1))
    tree_step, flat_step = jax.jit(ts.step), jax.jit(host.step)
    a, b = state0, state0
    for t in range(30):
        x = jax.tree.map(lambda leaf, t=t: leaf[t], xs)
        a, action_a, info_a = tree_step(a, x, policy[t])
        b, action_b, info_b = flat_step(b, host.pack(*x, policy[t]))
        np.testing.assert_array_equal(action_a, action_b)
        np.testing.assert_array_equal(info_a.indices, info_b.indices)
    jax.tree.map(np.testing.assert_array_equal, a, b)

    def body(state, inputs):
        state, action, info = ts.step(state, *inputs)
        return state, action

    scanned, actions = jax.jit(lambda s: jax.lax.scan(body, s, (xs, policy)))(state0)
    np.testing.assert_array_equal(actions[-1], action_a)
    jax.tree.map(np.testing.assert_array_equal, scanned, a)
    assert int(a.agent.step) > 0


def test_first_action_and_step_return_the_same_types():
    ts, host = _parts(Config(**SMALL))
    state = jax.jit(ts.init)(jax.random.PRNGKey(0))
    state, action, first = jax.jit(ts.first_action)(state, np.ones(3, np.float32))
    _, action2, info = jax.jit(host.step)(state, _packed(host, np.random.default_rng(0)))
    assert type(first) is type(info) and action.shape == action2.shape == (1,)
    assert (np.asarray(first.indices) == -1).all() and float(first.critic_loss) == 0.0


@pytest.mark.slow
def test_jitted_init_equals_eager_init():
    # The loop jits the init (one compile instead of hundreds of eager ops); the state,
    # and so every number of a run, must be the same bit for bit.
    config = Config(buffer="prioritized", n_step=3, noise="gaussian", hidden_sizes=(64, 32))
    ts = train_step_for(config, 3, 1)
    key = jax.random.PRNGKey(7)
    eager, jitted = jax.tree.leaves(ts.init(key)), jax.tree.leaves(jax.jit(ts.init)(key))
    assert len(eager) == len(jitted)
    for a, b in zip(eager, jitted):
        assert a.dtype == b.dtype and np.array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("axis_name", [RUNS_AXIS, None])
def test_a_step_vmapped_over_the_runs_axis_keeps_its_conditional_and_writes_the_buffer_in_place(axis_name):
    """Vmapped over ``RUNS_AXIS`` (as the batched loops vmap it), the update stays a
    conditional and the replay fields are written in place. Vmapped without the name, the
    per-run flag turns it into a select of both branches, and for a chunk of one run (a
    3-run batch's second chunk) XLA fuses the replay write into the batch's gather and
    copies whole replay fields each step to read the old values (``shared_over_runs``)."""
    cfg = Config(**{**SMALL, "buffer_size": 4099}, twin_critics=True, policy_delay=2,
                 target_policy_noise=0.2, noise="gaussian")
    ts = train_step_for(cfg, 24, 4)
    states = jax.vmap(ts.init)(jax.random.PRNGKey(0)[None])
    z = lambda *shape: jnp.zeros((1, *shape), jnp.float32)  # noqa: E731
    transition = EnvTransition(z(24), z(4), z(), z(24), z(), z())
    step = jax.jit(jax.vmap(ts.step, axis_name=axis_name), donate_argnums=0)
    hlo = step.lower(states, transition, z(24)).compile().as_text()
    copies = [line for line in hlo.splitlines() if "copy(" in line and ",4099" in line.split("copy(")[0]]
    if axis_name is None:
        assert "conditional(" not in hlo
        assert copies
    else:
        assert "conditional(" in hlo
        assert not copies, copies[:3]
    assert shared_over_runs(jnp.asarray(True))  # un-vmapped: the flag itself
