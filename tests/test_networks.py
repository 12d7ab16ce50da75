import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.networks import make_networks

OBS, ACT = 3, 1


@pytest.fixture(scope="module")
def nets():
    return make_networks(OBS, ACT, (256, 256))


def test_shapes(nets):
    actor = nets.actor_init(jax.random.PRNGKey(0))
    critic = nets.critic_init(jax.random.PRNGKey(1))
    assert actor["fc1"]["kernel"].shape == (OBS, 256)
    assert actor["fc2"]["kernel"].shape == (256, 256)
    assert actor["fc3"]["kernel"].shape == (256, ACT)
    assert critic["fc1"]["kernel"].shape == (OBS + ACT, 256)
    assert critic["fc3"]["kernel"].shape == (256, 1)
    obs = jnp.ones((7, OBS))
    act = nets.actor(actor, obs)
    assert act.shape == (7, ACT)
    assert nets.critic(critic, obs, act).shape == (7,)
    # Unbatched inputs work too.
    assert nets.actor(actor, jnp.ones(OBS)).shape == (ACT,)
    assert nets.critic(critic, jnp.ones(OBS), jnp.ones(ACT)).shape == ()


def test_actor_output_is_bounded(nets):
    actor = nets.actor_init(jax.random.PRNGKey(0))
    obs = 100.0 * jax.random.normal(jax.random.PRNGKey(2), (1000, OBS))
    a = nets.actor(actor, obs)
    assert jnp.all(jnp.abs(a) <= 1.0)
    assert float(jnp.max(jnp.abs(a))) > 0.99  # tanh saturates for large inputs


@pytest.mark.parametrize("layer", ["fc1", "fc2", "fc3"])
def test_init_statistics(nets, layer):
    # Xavier-uniform kernels: U(±√(6/(fan_in+fan_out))), variance bound²/3.
    # Torch-default biases: U(±1/√fan_in), variance bound²/3.
    kernels, biases = [], []
    for seed in range(20):
        p = nets.critic_init(jax.random.PRNGKey(seed))[layer]
        kernels.append(np.asarray(p["kernel"]).ravel())
        biases.append(np.asarray(p["bias"]).ravel())
    fan_in, fan_out = p["kernel"].shape
    k, b = np.concatenate(kernels), np.concatenate(biases)
    k_bound = math.sqrt(6.0 / (fan_in + fan_out))
    b_bound = 1.0 / math.sqrt(fan_in)
    assert np.all(np.abs(k) <= k_bound) and np.all(np.abs(b) <= b_bound)
    assert abs(k.mean()) < 4 * k_bound / math.sqrt(3 * k.size)
    assert k.var() == pytest.approx(k_bound**2 / 3, rel=0.1)
    assert b.var() == pytest.approx(b_bound**2 / 3, rel=0.25)
    assert np.abs(k).max() > 0.95 * k_bound  # really uniform up to the bound


def test_eager_jit_vmap_agree(nets):
    actor = nets.actor_init(jax.random.PRNGKey(0))
    critic = nets.critic_init(jax.random.PRNGKey(1))
    obs = jax.random.normal(jax.random.PRNGKey(3), (5, OBS))
    act = jax.random.uniform(jax.random.PRNGKey(4), (5, ACT), minval=-1, maxval=1)
    eager_a = nets.actor(actor, obs)
    eager_q = nets.critic(critic, obs, act)
    np.testing.assert_allclose(jax.jit(nets.actor)(actor, obs), eager_a, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(jax.jit(nets.critic)(critic, obs, act), eager_q, rtol=1e-6, atol=1e-6)
    vmapped_a = jax.vmap(nets.actor, in_axes=(None, 0))(actor, obs)
    vmapped_q = jax.vmap(nets.critic, in_axes=(None, 0, 0))(critic, obs, act)
    np.testing.assert_allclose(vmapped_a, eager_a, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(vmapped_q, eager_q, rtol=1e-6, atol=1e-6)
