import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.noise import gaussian, make_noise, ornstein_uhlenbeck


def _chains(noise, n_chains, n_steps, key, start=None):
    """Runs ``n_chains`` independent processes for ``n_steps``; returns [n_steps, n_chains, A]."""

    def run(key):
        state = noise.init() if start is None else start

        def body(state, k):
            x, state = noise.sample(k, state)
            return state, x

        return jax.lax.scan(body, state, jax.random.split(key, n_steps))[1]

    return jax.vmap(run, out_axes=1)(jax.random.split(key, n_chains))


def test_ou_stationary_variance_and_mean():
    theta, sigma, mu = 0.15, 0.2, 0.3
    noise = ornstein_uhlenbeck(2, theta, sigma, mu)
    xs = np.asarray(_chains(noise, 2000, 200, jax.random.PRNGKey(0)))
    tail = xs[100:]  # well past the mixing time 1/θ ≈ 7 steps
    expected_var = sigma**2 / (theta * (2 - theta))
    assert tail.mean() == pytest.approx(mu, abs=0.01)
    assert tail.var() == pytest.approx(expected_var, rel=0.05)


def test_ou_mean_reversion():
    # From x0 = 1 the mean decays as μ + (1-θ)^t (x0 - μ).
    theta, sigma = 0.15, 0.2
    noise = ornstein_uhlenbeck(1, theta, sigma)
    xs = np.asarray(_chains(noise, 4000, 20, jax.random.PRNGKey(1), start=jnp.ones(1)))
    t = np.arange(1, 21)
    np.testing.assert_allclose(xs.mean(axis=(1, 2)), (1 - theta) ** t, atol=0.02)


def test_ou_returns_state_and_resets():
    noise = ornstein_uhlenbeck(3, 0.15, 0.2, mu=0.5)
    state = noise.init()
    np.testing.assert_array_equal(state, 0.5)
    x, state2 = noise.sample(jax.random.PRNGKey(0), state)
    np.testing.assert_array_equal(x, state2)  # OU's sample is its new state
    x2, _ = noise.sample(jax.random.PRNGKey(0), state2)
    assert not np.allclose(x2, x)
    np.testing.assert_array_equal(noise.reset(state2), 0.5)


def test_gaussian_statistics():
    noise = gaussian(1, 0.3)
    xs = np.asarray(_chains(noise, 1000, 50, jax.random.PRNGKey(2)))
    assert xs.std() == pytest.approx(0.3, rel=0.03)
    assert xs.mean() == pytest.approx(0.0, abs=0.01)
    # Independent in time: lag-1 autocorrelation ≈ 0 (OU's would be 1-θ).
    assert abs(np.corrcoef(xs[1:].ravel(), xs[:-1].ravel())[0, 1]) < 0.02


@pytest.mark.parametrize("kind", ["ou", "gaussian"])
def test_eager_jit_vmap_agree(kind):
    noise = make_noise(Config(noise=kind), 2)
    state = noise.init() + 0.1
    key = jax.random.PRNGKey(3)
    eager = noise.sample(key, state)
    jitted = jax.jit(noise.sample)(key, state)
    keys = jax.random.split(key, 4)
    vmapped = jax.vmap(noise.sample, in_axes=(0, None))(keys, state)
    for a, b in zip(eager, jitted):
        np.testing.assert_allclose(a, b, rtol=1e-6)
    for i in range(4):
        single = noise.sample(keys[i], state)
        np.testing.assert_allclose(vmapped[0][i], single[0], rtol=1e-6)
