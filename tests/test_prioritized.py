"""Prioritized replay: the sampling distribution, importance weights, β schedule, priorities.

Distribution tests draw 200 000 items from a buffer with known priorities and compare
the counts with ``p^α / Σ p^α`` by a chi-square test (p > 0.001), at sampling seeds 0
and 1 (not tuned). "iid" draws batches of one, which makes the counts exactly
multinomial; "stratified" draws the real batches of 128, whose counts vary less than a
multinomial's, so there the chi-square test is conservative.

Covers: ddpg_jax/replay_settings.py
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from stepping import host_call

from ddpg_jax.checkpoint import load_checkpoint, save_checkpoint
from ddpg_jax.config import Config
from ddpg_jax.replay import nstep
from ddpg_jax.replay.base import Transition
from ddpg_jax.replay.prioritized import beta_schedule, make_prioritized_buffer
from ddpg_jax.replay.sum_tree import make_sum_tree
from ddpg_jax.train_step import train_step_for

DRAWS = 200_000
BATCH = 128


def example() -> Transition:
    z = jnp.zeros((), jnp.float32)
    return Transition(jnp.zeros(2), jnp.zeros(1), z, jnp.zeros(2), z, z)


def items(start: int, count: int, ends=None) -> Transition:
    t = jnp.arange(start, start + count, dtype=jnp.float32)
    end = jnp.zeros(count) if ends is None else jnp.asarray(ends, jnp.float32)
    return Transition(
        obs=jnp.stack([t, -t], 1), action=t[:, None] / 1000, reward=t, next_obs=jnp.stack([t + 1, -t], 1),
        terminated=jnp.zeros(count), episode_end=end,
    )


@functools.cache
def compiled(capacity: int, alpha: float, n_step: int = 1, beta0: float = 0.4, beta_steps: int = 1000):
    buf = make_prioritized_buffer(capacity, n_step=n_step, alpha=alpha, beta0=beta0,
                                  beta_steps=beta_steps)

    def add_all(state, xs):
        return jax.lax.scan(lambda s, x: (buf.add(s, x), None), state, xs)[0]

    def draws(key, state, mode):
        if mode == "iid":
            keys = jax.random.split(key, DRAWS)
            return jax.vmap(lambda k: buf.sample(k, state, 1).indices[0])(keys)
        keys = jax.random.split(key, -(-DRAWS // BATCH))
        return jax.vmap(lambda k: buf.sample(k, state, BATCH).indices)(keys).reshape(-1)

    return (
        buf,
        jax.jit(add_all),
        jax.jit(buf.set_priorities),
        jax.jit(draws, static_argnums=2),
        jax.jit(buf.sample, static_argnums=2),
    )


def filled(capacity, alpha, count, priorities, **kw):
    """A buffer after ``count`` adds (wrapping if count > capacity), slots set to ``priorities``."""
    buf, add_all, set_p, draws, sample = compiled(capacity, alpha, **kw)
    state = add_all(buf.init(example()), items(0, count))
    slots = np.arange(min(count, capacity), dtype=np.int32)
    state = set_p(state, slots, np.asarray(priorities, np.float32))
    return buf, state, draws, sample


def chi_square(counts: np.ndarray, probs: np.ndarray) -> float:
    keep = probs > 0
    assert counts[~keep].sum() == 0
    total = counts.sum()
    return stats.chisquare(counts[keep], probs[keep] / probs[keep].sum() * total).pvalue


KNOWN = np.random.default_rng(20160101).uniform(0.05, 4.0, 50).astype(np.float32)


@pytest.mark.parametrize("mode", ["iid", "stratified"])
@pytest.mark.parametrize("alpha", [0.6, 0.0])
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_frequencies_match_p_alpha(alpha, mode, seed):
    buf, state, draws, _ = filled(50, alpha, 50, KNOWN)
    idx = np.asarray(draws(jax.random.PRNGKey(seed), state, mode))
    counts = np.bincount(idx, minlength=50)
    assert counts.sum() >= DRAWS
    p = chi_square(counts, KNOWN.astype(np.float64) ** alpha)
    print(f"chi-square alpha={alpha} {mode} seed={seed}: p={p:.4f}")
    assert p > 0.001


@pytest.mark.parametrize("mode", ["iid", "stratified"])
@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.slow
def test_frequencies_match_after_wrap(mode, seed):
    """40 slots after 100 adds: the ring has wrapped twice and every slot is refilled."""
    prios = KNOWN[:40]
    buf, state, draws, _ = filled(40, 0.6, 100, prios)
    assert int(state.ring.size) == 40 and int(state.ring.insert_pos) == 20
    idx = np.asarray(draws(jax.random.PRNGKey(seed), state, mode))
    p = chi_square(np.bincount(idx, minlength=40), prios.astype(np.float64) ** 0.6)
    print(f"chi-square wrapped {mode} seed={seed}: p={p:.4f}")
    assert p > 0.001


@pytest.mark.parametrize("mode", ["iid", "stratified"])
def test_zero_priority_and_unwritten_slots_are_never_drawn(mode):
    prios = KNOWN[:30].copy()
    prios[::2] = 0.0  # every other item set to priority 0
    buf, state, draws, _ = filled(50, 0.6, 30, prios)  # slots 30..49 never written
    idx = np.asarray(draws(jax.random.PRNGKey(7), state, mode))
    assert set(np.unique(idx)) == set(np.flatnonzero(prios))


def test_zero_priority_is_never_drawn_even_at_alpha_zero():
    prios = np.ones(50, np.float32)
    prios[:10] = 0.0
    buf, state, draws, _ = filled(50, 0.0, 50, prios)
    idx = np.asarray(draws(jax.random.PRNGKey(3), state, "stratified"))
    assert idx.min() >= 10


def test_new_items_enter_at_the_maximum_priority_seen():
    buf, add_all, set_p, draws, _ = compiled(50, 0.6)
    state = add_all(buf.init(example()), items(0, 30))
    state = set_p(state, np.arange(30, dtype=np.int32), np.full(30, 1.0, np.float32))
    state = set_p(state, np.array([4], np.int32), np.array([7.0], np.float32))
    state = set_p(state, np.array([4], np.int32), np.array([0.5], np.float32))  # max seen stays 7
    assert float(state.max_priority) == 7.0
    state = add_all(state, items(30, 1))
    expected = np.full(50, 0.0)
    expected[:30] = 1.0
    expected[4] = 0.5**0.6
    expected[30] = 7.0**0.6
    np.testing.assert_allclose(np.asarray(make_sum_tree(50).leaves(state.tree)), expected, rtol=1e-6)
    idx = np.asarray(draws(jax.random.PRNGKey(0), state, "iid"))
    p = chi_square(np.bincount(idx, minlength=50), expected)
    share = np.mean(idx == 30)
    print(f"chi-square new item at max priority: p={p:.4f}, share {share:.4f}")
    assert p > 0.001
    assert abs(share - expected[30] / expected.sum()) < 0.005


@pytest.mark.parametrize("step", [0, 250, 1000, 5000])
def test_importance_weights_match_numpy(step):
    buf, state, _, sample = filled(50, 0.6, 50, KNOWN, beta0=0.4, beta_steps=1000)
    out = sample(jax.random.PRNGKey(step), state, 32, step)
    idx = np.asarray(out.indices)
    probs = KNOWN.astype(np.float64) ** 0.6
    probs /= probs.sum()
    beta = 0.4 + 0.6 * min(1.0, step / 1000)
    w = (50 * probs[idx]) ** -beta
    np.testing.assert_allclose(np.asarray(out.weights), w / w.max(), rtol=2e-5)
    assert float(np.max(out.weights)) == 1.0


def test_beta_reaches_one_on_schedule():
    beta = jax.jit(beta_schedule(0.4, 1000))
    np.testing.assert_allclose(float(beta(0)), 0.4, rtol=1e-6)
    np.testing.assert_allclose(float(beta(500)), 0.7, rtol=1e-6)
    assert float(beta(999)) < 1.0
    assert float(beta(1000)) == 1.0 and float(beta(10**6)) == 1.0
    values = np.asarray(jax.vmap(beta)(jnp.arange(0, 1200, 100)))
    assert np.all(np.diff(values) >= 0)


def test_set_priorities_duplicates_last_wins_and_negative_indices_skip():
    buf, state, _, _ = filled(50, 1.0, 50, np.ones(50, np.float32))
    _, _, set_p, _, _ = compiled(50, 1.0)
    state = set_p(state, np.array([3, 3, -1, 5], np.int32), np.array([2.0, 4.0, 99.0, 0.0], np.float32))
    leaves = np.asarray(make_sum_tree(50).leaves(state.tree))
    assert leaves[3] == 4.0 and leaves[5] == 0.0 and leaves[0] == 1.0
    assert float(state.max_priority) == 4.0  # the skipped 99 does not count


@pytest.mark.slow
def test_fused_step_with_per_and_n_step_learns_and_does_not_recompile(tmp_path):
    """A short fused run: priorities move off their initial value, the invariant
    'ready slots > 0, others 0' holds, and nothing recompiles after the first step."""

    cfg = Config(buffer="prioritized", n_step=3, buffer_size=300, batch_size=16,
                 learning_starts=20, hidden_sizes=(16, 16), per_beta_steps=100)
    base = train_step_for(cfg, 3, 1)
    ts = host_call(base)
    step = jax.jit(ts.step, donate_argnums=0)
    state = jax.jit(base.init)(jax.random.PRNGKey(0))  # one compile instead of many eager ops
    rng = np.random.default_rng(0)
    obs = rng.normal(size=3)
    for t in range(400):  # wraps the 300-slot ring; episodes of 50 steps, some terminated
        nxt = rng.normal(size=3)
        end = (t + 1) % 50 == 0
        term, trunc = end and t % 100 == 49, end and t % 100 != 49
        state, _, losses = step(state, ts.pack(obs, [0.1], -1.0, nxt, term, trunc, nxt))
        obs = nxt
        if t == 1:
            sizes_after_warmup = step._cache_size()
    assert step._cache_size() == sizes_after_warmup == 1
    assert int(state.agent.step) > 0
    leaves = np.asarray(make_sum_tree(300).leaves(state.buffer.tree))
    ring = state.buffer.ring
    c = int(nstep.num_incomplete(ring.data, ring.insert_pos, ring.size, 3))
    newest = [(int(ring.insert_pos) - k) % 300 for k in range(1, c + 1)]
    assert (leaves[newest] == 0).all()
    others = np.setdiff1d(np.arange(300), newest)
    assert (leaves[others] > 0).all()
    assert len(np.unique(leaves[others])) > 10  # updated from TD errors
    assert float(state.buffer.max_priority) >= 1.0
    assert np.isfinite(float(losses.critic_loss))

    # The sum tree, max priority and episode-end flags are checkpointed with the rest:
    # a reloaded state continues exactly as the original does.
    path = save_checkpoint(tmp_path / "ckpt.npz", state, cfg.to_dict())
    loaded, _ = load_checkpoint(path, jax.eval_shape(base.init, jax.random.PRNGKey(0)))
    packed = ts.pack(obs, [0.3], -0.5, obs + 1, False, False, obs + 1)
    for _ in range(3):
        state, a1, _ = step(state, packed)
        loaded, a2, _ = step(loaded, packed)
        np.testing.assert_array_equal(np.asarray(a1), np.asarray(a2))
    for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(loaded), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("field, value, allowed", [
    ("buffer", "ranked", "'uniform' or 'prioritized'"),
    ("n_step", 0, "an integer >= 1"),
    ("per_alpha", -0.1, "a number >= 0"),
    ("per_beta0", 1.5, r"a number in \[0, 1\]"),
    ("per_beta0", -0.1, r"a number in \[0, 1\]"),
    ("per_beta_steps", 0, "an integer >= 1"),
    ("per_eps", 0.0, r"a number >= 1.175e-38 \(float32's smallest normal\)"),
    ("n_step", 2.0, "an integer"),
])
def test_config_rejects_invalid_replay_settings(field, value, allowed):
    with pytest.raises(ValueError, match=f"{field}={value!r} is invalid; allowed: {allowed}"):
        Config(**{field: value})


def test_config_rejects_n_step_above_buffer_size():
    with pytest.raises(ValueError, match="n_step=10 is larger than buffer_size=5"):
        Config(n_step=10, buffer_size=5, batch_size=4, learning_starts=4)


def test_buffer_factory_rejects_bad_arguments():
    with pytest.raises(ValueError, match="alpha=-1"):
        make_prioritized_buffer(10, alpha=-1.0)
    with pytest.raises(ValueError, match="beta0=2"):
        make_prioritized_buffer(10, beta0=2.0)
    with pytest.raises(ValueError, match="n_step=11 is larger than the capacity 10"):
        make_prioritized_buffer(10, n_step=11)


def test_huge_priorities_keep_the_total_finite():
    """1e6^10 overflows float32; capped leaves keep sampling defined."""
    buf, state, draws, sample = filled(50, 10.0, 50, np.full(50, 1e6, np.float32))
    assert np.isfinite(float(make_sum_tree(50).total(state.tree)))
    out = sample(jax.random.PRNGKey(0), state, 32, 0)
    assert np.isfinite(np.asarray(out.weights)).all()

