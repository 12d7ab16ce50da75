"""The torch reference's n-step and prioritized buffers against the JAX buffers.

The torch ``NStepReplayBuffer`` is an accumulator (the tutorial's deque, flushed at
every episode end); the JAX buffers assemble the same windows at sample time. On random
streams that mix terminations, truncations and wrap-around, after every push, both
must agree on which slots are ready and on every ready slot's n-step item. The torch
``PrioritizedReplayBuffer`` (a flat array and a cumulative sum) must draw the same slots
as the JAX sum tree from the same uniforms, and give the same weights and ``p^α``.
Everything runs in float64 (``jax.enable_x64``) so that the comparison is exact up to
the order of a few additions.

Covers: ddpg_jax/torch_ref/replay.py
"""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

if os.environ.get("DDPG_JAX_REQUIRE_TORCH"):
    import torch
else:
    torch = pytest.importorskip("torch", reason="the torch reference needs PyTorch: pip install torch==2.13.0")

from ddpg_jax import torch_ref  # noqa: E402
from ddpg_jax.config import Config  # noqa: E402
from ddpg_jax.replay import nstep  # noqa: E402
from ddpg_jax.replay.base import Transition  # noqa: E402
from ddpg_jax.replay.prioritized import make_prioritized_buffer, stratified_uniforms  # noqa: E402
from ddpg_jax.replay.sum_tree import make_sum_tree  # noqa: E402
from ddpg_jax.replay.uniform import make_uniform_buffer  # noqa: E402
from ddpg_jax.torch_ref.replay import beta_by_updates  # noqa: E402

GAMMA = 0.97
CAPACITY = 13


def stream(seed: int, count: int) -> dict[str, np.ndarray]:
    """Random steps; ~20% end an episode, half of those by termination. ``done`` (no
    bootstrap) is the termination; observations name their step."""
    rng = np.random.default_rng(seed)
    end = rng.uniform(size=count) < 0.2
    terminated = end & (rng.uniform(size=count) < 0.5)
    t = np.arange(count, dtype=np.float64)
    return dict(obs=np.stack([t, -t], 1), action=t[:, None] / 100, reward=rng.normal(size=count),
                next_obs=np.stack([t + 1000, -t], 1), done=terminated.astype(np.float64),
                episode_end=end.astype(np.float64))


def jax_item(data, i: int) -> Transition:
    return Transition(obs=jnp.asarray(data["obs"][i]), action=jnp.asarray(data["action"][i]),
                      reward=jnp.asarray(data["reward"][i]), next_obs=jnp.asarray(data["next_obs"][i]),
                      terminated=jnp.asarray(data["done"][i]), episode_end=jnp.asarray(data["episode_end"][i]))


def push(ref, data, i: int) -> None:
    ref.push(data["obs"][i], data["action"][i], data["reward"][i], data["next_obs"][i], data["done"][i],
             episode_end=bool(data["episode_end"][i]))


def jax_ready_slots(buf, state) -> set[int]:
    """The ready items are the oldest ``num_ready`` in ring order."""
    ring = state if not buf.prioritized else state.ring
    oldest = int(ring.insert_pos) - int(ring.size)
    return {(oldest + r) % CAPACITY for r in range(int(buf.num_ready(state)))}


@functools.cache
def assemble_all(n: int):
    """The n-step items of all CAPACITY slots (fixed shape, so one compilation)."""

    def run(ring):
        return nstep.assemble(ring.data, jnp.arange(CAPACITY), ring.insert_pos, ring.size, n,
                              nstep.discount_powers(GAMMA, n))

    return jax.jit(run)


def assert_items_equal(ref, buf, state, slots: list[int]) -> None:
    ring = state if not buf.prioritized else state.ring
    ours = jax.tree.map(lambda x: np.asarray(x)[np.asarray(slots, np.int64)], assemble_all(buf.n_step)(ring))
    theirs = ref.sample(torch.tensor(slots, dtype=torch.int64))
    gamma_n = GAMMA if theirs.gamma_n is None else theirs.gamma_n[:, 0].numpy()
    np.testing.assert_array_equal(ours.obs, theirs.state.numpy())
    np.testing.assert_array_equal(ours.action, theirs.action.numpy())
    np.testing.assert_array_equal(ours.next_obs, theirs.next_state.numpy())
    np.testing.assert_allclose(ours.reward, theirs.reward[:, 0].numpy(), rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(ours.discount, (1 - theirs.done[:, 0].numpy()) * gamma_n, rtol=1e-15)


@pytest.mark.parametrize("n", [1, 3, 5])
@pytest.mark.parametrize("seed", [0, 1])
def test_nstep_items_match_the_jax_windows_after_every_push(n, seed):
    count = 45  # the ring of 13 wraps three times
    data = stream(seed, count)
    with jax.enable_x64(True):
        buf = make_uniform_buffer(CAPACITY, n, GAMMA)
        add = jax.jit(buf.add)
        state = buf.init(jax_item(data, 0))
        ref = torch_ref.NStepReplayBuffer(CAPACITY, 2, 1, n, GAMMA, torch.float64)
        for i in range(count):
            state = add(state, jax_item(data, i))
            push(ref, data, i)
            ready = jax_ready_slots(buf, state)
            assert set(torch.nonzero(ref.ready).flatten().tolist()) == ready, f"after push {i}"
            assert ref.num_ready() == len(ready) and len(ref) == int(state.size)
            assert_items_equal(ref, buf, state, sorted(ready))


def test_tail_flush_keeps_every_step_of_every_episode():
    """The tutorial clears its deque at done and so loses the last n - 1 starts of each
    episode; this buffer writes them with shorter windows."""
    ref = torch_ref.NStepReplayBuffer(100, 1, 1, n_step=3, gamma=0.5, dtype=torch.float64)
    lengths = [10, 2, 1, 7]
    t = 0
    for length in lengths:
        for k in range(length):
            last = k == length - 1
            ref.push([t], [0.0], 1.0, [t + 1], done=0.0, episode_end=last)  # truncations
            t += 1
    assert ref.num_ready() == len(ref) == sum(lengths)
    batch = ref.sample(torch.arange(sum(lengths)))
    # Episode one: 8 full windows (1 + 0.5 + 0.25), then the two tail windows.
    np.testing.assert_allclose(batch.reward[:10, 0].numpy(), [1.75] * 8 + [1.5, 1.0])
    np.testing.assert_allclose(batch.gamma_n[:10, 0].numpy(), [0.125] * 8 + [0.25, 0.5])
    # Windows stop at the episode end: step 9's next state is its own, not episode two's.
    np.testing.assert_array_equal(batch.next_state[:10, 0].numpy(), [3, 4, 5, 6, 7, 8, 9, 10, 10, 10])
    with pytest.raises(ValueError, match="no complete n-step item"):
        ref.sample(torch.tensor([25]))


def test_windows_stop_at_truncation_even_when_it_bootstraps():
    """With done = terminated (bootstrapping through the time limit), the tutorial's
    deque would run a window into the next episode; this one stops at the truncation
    and keeps bootstrapping (done 0) from the truncated episode's last next state."""
    ref = torch_ref.NStepReplayBuffer(10, 1, 1, n_step=3, gamma=0.9, dtype=torch.float64)
    for t, end in enumerate([False, True, False, False, False]):
        ref.push([t], [0.0], 1.0, [t + 100], done=0.0, episode_end=end)
    batch = ref.sample(torch.tensor([0, 1, 2]))
    np.testing.assert_array_equal(batch.next_state[:, 0].numpy(), [101, 101, 104])
    np.testing.assert_allclose(batch.gamma_n[:, 0].numpy(), [0.81, 0.9, 0.729])
    np.testing.assert_array_equal(batch.done[:, 0].numpy(), [0, 0, 0])


@pytest.mark.parametrize("n", [1, 3])
def test_prioritized_draws_weights_and_priorities_match_the_sum_tree(n):
    """Same pushes (wrapped), same priority updates, same uniforms: the same slots, and
    weights and p^α equal to float64 rounding."""
    count, batch = 45, 256
    data = stream(7, count)
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        buf = make_prioritized_buffer(CAPACITY, n, GAMMA, alpha=0.7, beta0=0.3, beta_steps=10,
                                      dtype=jnp.float64)
        add, set_p = jax.jit(buf.add), jax.jit(buf.set_priorities)
        sample = jax.jit(buf.sample, static_argnums=2)
        leaves = make_sum_tree(CAPACITY, dtype=jnp.float64).leaves
        state = buf.init(jax_item(data, 0))
        ref = torch_ref.PrioritizedReplayBuffer(CAPACITY, 2, 1, 0.7, n, GAMMA, torch.float64)
        for i in range(count):
            state = add(state, jax_item(data, i))
            push(ref, data, i)
            np.testing.assert_allclose(leaves(state.tree), ref.powered().numpy(), rtol=1e-14)
            if i < 5 or i % 4:
                continue
            key = jax.random.PRNGKey(i)
            out = sample(key, state, batch, i)
            own = ref.find(torch.from_numpy(np.array(stratified_uniforms(key, batch, jnp.float64))))
            np.testing.assert_array_equal(own.numpy(), np.asarray(out.indices))
            weights = ref.weights(own, beta_by_updates(0.3, 10, i))
            np.testing.assert_allclose(np.asarray(out.weights), weights.numpy(), rtol=1e-13)
            assert_items_equal(ref, buf, state, np.asarray(out.indices).tolist())
            # New priorities for a prefix of the batch (duplicates included; zeros too).
            new = rng.choice([0.0, 0.5, 2.0, 7.0], size=16)
            state = set_p(state, out.indices[:16], jnp.asarray(new))
            ref.update_priorities(own[:16], torch.from_numpy(new))
            assert float(state.max_priority) == ref.max_priority
            np.testing.assert_allclose(leaves(state.tree), ref.powered().numpy(), rtol=1e-14)


def test_prioritized_semantics():
    ref = torch_ref.PrioritizedReplayBuffer(8, 1, 1, alpha=0.5, n_step=1, dtype=torch.float64)
    for t in range(4):
        ref.push([t], [0.0], 0.0, [t], 0.0, episode_end=False)
    # New items enter at priority 1; slots never written stay 0 and are never drawn.
    np.testing.assert_array_equal(ref.priorities.numpy(), [1, 1, 1, 1, 0, 0, 0, 0])
    ref.update_priorities(torch.tensor([0, 1, 1]), torch.tensor([9.0, 4.0, 0.0]))
    # Duplicates: the last write wins; 0 at α = 0.5 stays 0 (never drawn).
    np.testing.assert_array_equal(ref.priorities.numpy()[:4], [9, 0, 1, 1])
    assert ref.powered()[1] == 0.0
    drawn = ref.find(torch.rand(10_000, generator=torch.Generator().manual_seed(0), dtype=torch.float64))
    assert set(drawn.tolist()) == {0, 2, 3}
    # Stratified draws follow p^α: slot 0 has 3 / 5 of the mass.
    assert abs((drawn == 0).double().mean().item() - 0.6) < 0.01
    # The max priority is the largest ever set: lowering slot 0 does not lower it.
    ref.update_priorities(torch.tensor([0]), torch.tensor([0.25]))
    ref.push([4], [0.0], 0.0, [4], 0.0, episode_end=False)
    assert ref.max_priority == 9.0 and ref.priorities[4] == 9.0
    # Weights: (N P)^-β over the batch's largest; the lowest-priority item gets 1.
    w = ref.weights(torch.tensor([0, 2, 4]), beta=1.0)
    p = np.array([0.25, 1.0, 9.0]) ** 0.5
    np.testing.assert_allclose(w.numpy(), (1 / p) / (1 / p).max())


def test_factory_picks_the_buffer_the_config_asks_for():
    def kind(**kw):
        return type(torch_ref.make_replay_buffer(Config(buffer_size=200, **kw), 3, 1))

    assert kind() is torch_ref.ReplayBuffer
    assert kind(n_step=3) is torch_ref.NStepReplayBuffer
    assert kind(buffer="prioritized") is torch_ref.PrioritizedReplayBuffer
    per = torch_ref.make_replay_buffer(Config(buffer="prioritized", n_step=4, per_alpha=0.3), 3, 1)
    assert per.n_step == 4 and per.alpha == 0.3


def test_train_with_per_and_n_step_runs_and_is_reproducible():
    config = Config(hidden_sizes=(16, 16), batch_size=32, learning_starts=32, buffer_size=1000,
                    total_steps=250, buffer="prioritized", n_step=3)
    first = torch_ref.train(config, threads=1)
    second = torch_ref.train(config, threads=1)
    assert first.episode_returns == second.episode_returns
    buffer = first.agent.replay_buffer
    # Every step of the finished episode is an item; the last two of the open one wait.
    assert len(buffer) == 250 and buffer.num_ready() == 248
    assert first.agent.updates == 250 - 34 + 1
    assert "weights" in first.losses and first.losses["weights"].max() == 1.0
    assert buffer.max_priority > 0 and torch.isfinite(buffer.powered()).all()
