"""The PyTorch reference on its own, and its conversion to and from the JAX agent.

Covers: ddpg_jax/torch_ref/convert.py, ddpg_jax/torch_ref/ddpg.py
Covers: ddpg_jax/torch_ref/networks.py, ddpg_jax/torch_ref/noise.py
Covers: ddpg_jax/torch_ref/train.py
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

# CI sets DDPG_JAX_REQUIRE_TORCH so that a missing torch fails there instead of skipping.
if os.environ.get("DDPG_JAX_REQUIRE_TORCH"):
    import torch
else:
    torch = pytest.importorskip("torch", reason="the torch reference needs PyTorch: pip install torch==2.13.0")

from ddpg_jax import torch_ref  # noqa: E402
from ddpg_jax.agent import make_agent  # noqa: E402
from ddpg_jax.config import Config  # noqa: E402
from ddpg_jax.networks import make_networks  # noqa: E402
from ddpg_jax.noise import gaussian, ornstein_uhlenbeck  # noqa: E402
from ddpg_jax.parity import difference, flatten_state  # noqa: E402
from ddpg_jax.replay.base import Transition  # noqa: E402
from ddpg_jax.replay.ring import make_ring_buffer  # noqa: E402
from ddpg_jax.torch_ref import convert  # noqa: E402

OBS, ACT = 3, 1


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _obs_action(n, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.uniform([-1, -1, -8], [1, 1, 8], (n, OBS)).astype(np.float32)
    return obs, rng.uniform(-1, 1, (n, ACT)).astype(np.float32)


def test_modules_have_the_tutorials_layout():
    actor = torch_ref.Actor(OBS, ACT, (256, 256))
    critic = torch_ref.Critic(OBS, ACT, (256, 256))
    assert {k: tuple(v.shape) for k, v in actor.state_dict().items()} == {
        "fc1.weight": (256, 3), "fc1.bias": (256,), "fc2.weight": (256, 256),
        "fc2.bias": (256,), "fc3.weight": (1, 256), "fc3.bias": (1,)}
    assert critic.state_dict()["fc1.weight"].shape == (256, OBS + ACT)
    obs, action = (torch.from_numpy(x) for x in _obs_action(64))
    assert actor(obs).shape == (64, ACT) and actor(obs).abs().max() <= 1
    assert critic(obs, action).shape == (64, 1)


# float32 forwards through 256-wide layers: torch and XLA sum the dot products in their
# own orders, which differ by CPU (AVX2 or AVX-512 kernels), so the outputs agree to a
# few ulps per layer: up to 1.4e-6 relative measured on an AMD EPYC, under 1e-6 on a
# Xeon. FORWARD_RTOL allows 8x the larger; the parity that matters is float64's.
FORWARD_RTOL = 1e-5


def test_forward_matches_jax_from_jax_weights():
    nets = make_networks(OBS, ACT, (256, 256))
    actor_key, critic_key = jax.random.split(jax.random.PRNGKey(3))
    actor_params = jax.jit(nets.actor_init)(actor_key)
    critic_params = jax.jit(nets.critic_init)(critic_key)
    actor, critic = torch_ref.Actor(OBS, ACT), torch_ref.Critic(OBS, ACT)
    actor.load_state_dict(convert.params_to_state_dict(actor_params))
    critic.load_state_dict(convert.params_to_state_dict(critic_params))
    obs, action = _obs_action(1000)
    with torch.no_grad():
        ta = actor(torch.from_numpy(obs)).numpy()
        tq = critic(torch.from_numpy(obs), torch.from_numpy(action))[:, 0].numpy()
    assert difference(jax.jit(nets.actor)(actor_params, obs), ta)[1] <= FORWARD_RTOL
    assert difference(jax.jit(nets.critic)(critic_params, obs, action), tq)[1] <= FORWARD_RTOL


def test_forward_matches_jax_from_torch_weights():
    nets = make_networks(OBS, ACT, (256, 256))
    agent = torch_ref.DDPG(Config(seed=5), OBS, ACT)
    actor_params = convert.state_dict_to_params(agent.actor.state_dict())
    critic_params = convert.state_dict_to_params(agent.critic.state_dict())
    obs, action = _obs_action(1000, seed=1)
    with torch.no_grad():
        ta = agent.actor(torch.from_numpy(obs)).numpy()
        tq = agent.critic(torch.from_numpy(obs), torch.from_numpy(action))[:, 0].numpy()
    assert difference(jax.jit(nets.actor)(actor_params, obs), ta)[1] <= FORWARD_RTOL
    assert difference(jax.jit(nets.critic)(critic_params, obs, action), tq)[1] <= FORWARD_RTOL


@given(st.lists(st.integers(1, 9), min_size=1, max_size=3), st.sampled_from([np.float32, np.float64]))
def test_params_round_trip_exactly(hidden_sizes, dtype):
    rng = np.random.default_rng(len(hidden_sizes))
    sizes = [OBS + ACT, *hidden_sizes, 1]
    params = {f"fc{i + 1}": {"kernel": rng.standard_normal((a, b)).astype(dtype),
                             "bias": rng.standard_normal(b).astype(dtype)}
              for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True))}
    state_dict = convert.params_to_state_dict(params)
    assert list(state_dict) == [f"fc{i}.{k}" for i in range(1, len(hidden_sizes) + 2)
                                for k in ("weight", "bias")]
    assert all(v.dtype == getattr(torch, np.dtype(dtype).name) for v in state_dict.values())
    with jax.enable_x64(True):
        back = convert.state_dict_to_params(state_dict)
        assert jax.tree.structure(back) == jax.tree.structure(params)
        for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(params), strict=True):
            assert a.dtype == b.dtype
            np.testing.assert_array_equal(a, b)


def test_float64_weights_need_x64():
    state_dict = torch_ref.Actor(OBS, ACT, (4,)).to(torch.float64).state_dict()
    with pytest.raises(ValueError, match="jax_enable_x64"):
        convert.state_dict_to_params(state_dict)


def _batch(n, seed):
    rng = np.random.default_rng(seed)
    obs, action = _obs_action(n, seed)
    return torch_ref.Batch(torch.from_numpy(obs), torch.from_numpy(action),
                           torch.from_numpy(rng.uniform(-16, 0, (n, 1)).astype(np.float32)),
                           torch.from_numpy(_obs_action(n, seed + 1)[0]),
                           torch.from_numpy((rng.uniform(size=(n, 1)) < 0.2).astype(np.float32)))


def test_agent_state_round_trips_through_torch_with_adam_moments():
    config = Config(hidden_sizes=(32, 32))
    agent = torch_ref.DDPG(config, OBS, ACT)
    for k in range(3):
        agent.update(_batch(64, k))
    state = convert.agent_state_from_torch(agent)
    template = jax.eval_shape(make_agent(config, OBS, ACT).init, jax.random.PRNGKey(0))
    assert jax.tree.structure(state) == jax.tree.structure(template)
    assert int(state.step) == 3 and int(state.critic_opt[0].count) == 3

    fresh = torch_ref.DDPG(config, OBS, ACT, seed=99)
    convert.load_agent_state(fresh, state)
    for name, value in flatten_state(convert.agent_state_from_torch(fresh)).items():
        np.testing.assert_array_equal(value, flatten_state(state)[name], err_msg=name)
    # And the two torch agents go on identically: the Adam steps and moments carried over.
    batch = _batch(64, 7)
    agent.update(batch)
    fresh.update(batch)
    for (name, a), b in zip(agent.critic.state_dict().items(), fresh.critic.state_dict().values(),
                            strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)


def test_jax_continues_from_a_torch_state():
    """torch -> JAX: after 3 torch updates (non-zero Adam moments, step 3), one more update
    on each side from the converted state agrees to 1e-5."""
    config = Config(hidden_sizes=(64, 64))
    agent = torch_ref.DDPG(config, OBS, ACT)
    for k in range(3):
        agent.update(_batch(128, k))
    state = convert.agent_state_from_torch(agent)
    batch = _batch(128, 10)
    jax_batch = make_jax_batch(batch, config.gamma)
    new_state, info = jax.jit(make_agent(config, OBS, ACT).update)(jax.random.PRNGKey(0), state, jax_batch)
    torch_info = agent.update(batch)
    assert difference(info.critic_loss, torch_info["critic_loss"])[1] <= 1e-5
    theirs = flatten_state(convert.agent_state_from_torch(agent))
    for name, value in flatten_state(new_state).items():
        assert difference(value, theirs[name])[1] <= 1e-5, name


def make_jax_batch(batch, gamma):
    from ddpg_jax.replay import Batch

    return Batch(jnp.asarray(batch.state.numpy()), jnp.asarray(batch.action.numpy()),
                 jnp.asarray(batch.reward[:, 0].numpy()), jnp.asarray(batch.next_state.numpy()),
                 gamma * (1.0 - jnp.asarray(batch.done[:, 0].numpy())))


@pytest.mark.slow
def test_initialisation_matches_torch_distribution():
    """Kolmogorov-Smirnov, JAX's init against torch's, for every weight and bias of both
    networks (64 initialisations each side, pooled per layer)."""
    from scipy import stats

    seeds, cap = 64, 20_000
    nets = make_networks(OBS, ACT, (256, 256))
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    jax_nets = {"actor": jax.jit(jax.vmap(lambda k: nets.actor_init(k)))(keys),
                "critic": jax.jit(jax.vmap(lambda k: nets.critic_init(k)))(keys)}
    torch_nets = {"actor": [], "critic": []}
    with torch.random.fork_rng(devices=[]):
        for s in range(seeds):
            torch.manual_seed(s)
            torch_nets["actor"].append(torch_ref.Actor(OBS, ACT).state_dict())
            torch_nets["critic"].append(torch_ref.Critic(OBS, ACT).state_dict())
    rng = np.random.default_rng(0)

    def pooled(x):
        x = np.asarray(x, np.float64).ravel()
        return rng.choice(x, cap, replace=False) if x.size > cap else x

    for net in ("actor", "critic"):
        for layer, leaves in jax_nets[net].items():
            fan_out, fan_in = torch_nets[net][0][f"{layer}.weight"].shape
            for leaf, torch_leaf, bound in (("kernel", "weight", np.sqrt(6 / (fan_in + fan_out))),
                                            ("bias", "bias", 1 / np.sqrt(fan_in))):
                ours = pooled(leaves[leaf])
                theirs = pooled(np.stack([sd[f"{layer}.{torch_leaf}"].numpy() for sd in torch_nets[net]]))
                assert np.abs(ours).max() <= bound and np.abs(theirs).max() <= bound
                p = stats.ks_2samp(ours, theirs).pvalue
                assert p > 1e-3, f"{net}.{layer}.{leaf}: KS p={p:.2g}"


def test_noise_matches_jax():
    """Fed the standard normals that the JAX processes draw from their keys, torch's OU and
    Gaussian noise give the same samples (float64), across a reset."""
    keys = jax.random.split(jax.random.PRNGKey(0), 60)
    with jax.enable_x64(True):
        for jax_noise, ref in ((ornstein_uhlenbeck(2, 0.15, 0.2, 0.1),
                                torch_ref.OUNoise(2, 0.1, 0.15, 0.2, torch.float64)),
                               (gaussian(2, 0.3), torch_ref.GaussianNoise(2, 0.3, torch.float64))):
            state = jax_noise.init(jnp.float64)
            for t, key in enumerate(keys):
                if t == 30:
                    state = jax_noise.reset(state)
                    ref.reset()
                ours, state = jax_noise.sample(key, state)
                normal = np.array(jax.random.normal(key, (2,), jnp.float64))
                np.testing.assert_allclose(ref.sample(torch.from_numpy(normal)).numpy(), ours,
                                           rtol=1e-12, atol=1e-15)


def test_replay_buffer_is_a_ring_like_the_jax_one():
    ring = make_ring_buffer(3)
    example = Transition(jnp.zeros(OBS), jnp.zeros(ACT), jnp.zeros(()), jnp.zeros(OBS), jnp.zeros(()),
                         jnp.zeros(()))
    jax_state = ring.init(example)
    ref = torch_ref.ReplayBuffer(3, OBS, ACT)
    for i in range(5):
        obs = np.full(OBS, i, np.float32)
        jax_state = ring.add(jax_state, Transition(obs, np.full(ACT, -i, np.float32),
                                                   np.float32(i), obs + 1, np.float32(i % 2),
                                                   np.float32(0)))
        ref.push(obs, np.full(ACT, -i), float(i), obs + 1, i % 2)
    assert len(ref) == int(jax_state.size) == 3 and ref.position == int(jax_state.insert_pos) == 2
    batch = ref.sample(torch.tensor([0, 1, 2, 2]))
    np.testing.assert_array_equal(batch.state[:, 0].numpy(), [3, 4, 2, 2])
    np.testing.assert_array_equal(batch.state.numpy(), np.asarray(jax_state.data.obs)[[0, 1, 2, 2]])
    np.testing.assert_array_equal(batch.done[:, 0].numpy(), [1, 0, 0, 0])
    assert batch.reward.shape == (4, 1)


def test_train_runs_and_is_reproducible():
    config = Config(hidden_sizes=(16, 16), batch_size=32, learning_starts=32, warmup_steps=50,
                    buffer_size=1000, total_steps=250)
    first = torch_ref.train(config, threads=1)
    second = torch_ref.train(config, threads=1)
    assert len(first.episode_returns) == 1 and first.steps_per_second > 0
    assert first.episode_returns == second.episode_returns
    assert first.agent.updates == config.total_steps - config.learning_starts + 1
    assert torch.isfinite(first.losses["critic_loss"])
    assert torch_ref.benchmark_steps_per_second(config.replace(total_steps=50)) > 0
