"""The JAX Pendulum against Gymnasium's ``Pendulum-v1``: the same step from the same state,
the same time limit, the same start distribution; and eager == jit == vmap."""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.envs import Pendulum, PendulumState, make_pendulum
from ddpg_jax.envs.pendulum_jax import angle_normalize

ATOL = 1e-5  # float32 against Gymnasium's float64 arithmetic


def _states_and_actions(seed, n):
    """Random states (θ over several turns, θ̇ over the speed range, plus edge values) and
    torques, a third of them beyond ±2 so the clip is exercised; ``n >= 12``."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-30.0, 30.0, n)
    theta[:8] = [0.0, np.pi, -np.pi, 2 * np.pi, 3 * np.pi, -5 * np.pi, 29.9, -29.9]
    thetadot = rng.uniform(-8.0, 8.0, n)
    thetadot[8:12] = [8.0, -8.0, 7.99, 0.0]
    action = rng.uniform(-3.0, 3.0, (n, 1))
    action[:6, 0] = [2.0, -2.0, 0.0, 1e3, -1e3, 2.0001]
    return (theta.astype(np.float32), thetadot.astype(np.float32), action.astype(np.float32))


def _gym_step(env, theta, thetadot, action):
    """Gymnasium's step from ``(theta, thetadot)``; returns (obs, reward, new state)."""
    env.unwrapped.state = np.array([theta, thetadot], np.float64)
    obs, reward, terminated, truncated, _ = env.unwrapped.step(action)
    assert not terminated and not truncated
    return obs, reward, np.array(env.unwrapped.state)


def test_constants_match_gymnasium():
    env = gym.make("Pendulum-v1")
    penv = make_pendulum()
    assert isinstance(penv, Pendulum)
    assert penv.obs_dim == env.observation_space.shape[0] == 3
    assert penv.act_dim == env.action_space.shape[0] == 1
    np.testing.assert_array_equal(penv.action_low, env.action_space.low)
    np.testing.assert_array_equal(penv.action_high, env.action_space.high)
    assert penv.action_low.dtype == env.action_space.dtype == np.float32
    assert penv.max_episode_steps == env.spec.max_episode_steps == 200
    u = env.unwrapped
    assert (u.g, u.m, u.l, u.dt, u.max_speed, u.max_torque) == (10.0, 1.0, 1.0, 0.05, 8, 2.0)
    env.close()


@pytest.mark.parametrize("g", [10.0, 9.81])
@pytest.mark.parametrize("seed", [0, 1])
def test_step_matches_gymnasium_from_random_states(g, seed):
    n = 600
    theta, thetadot, action = _states_and_actions(seed, n)
    penv = make_pendulum(g=g)
    states = PendulumState(jnp.asarray(theta), jnp.asarray(thetadot), jnp.zeros(n, jnp.int32))
    new, obs, reward, terminated, truncated = jax.jit(jax.vmap(penv.step))(
        states, jnp.asarray(action))
    assert obs.dtype == reward.dtype == new.theta.dtype == jnp.float32
    assert not terminated.any() and not truncated.any()
    np.testing.assert_array_equal(new.t, 1)

    env = gym.make("Pendulum-v1", g=g)
    env.reset(seed=seed)
    ref = [_gym_step(env, theta[i], thetadot[i], action[i]) for i in range(n)]
    env.close()
    np.testing.assert_allclose(obs, np.stack([r[0] for r in ref]), rtol=0, atol=ATOL)
    np.testing.assert_allclose(reward, np.array([r[1] for r in ref]), rtol=0, atol=ATOL)
    ref_state = np.stack([r[2] for r in ref])
    np.testing.assert_allclose(new.theta, ref_state[:, 0], rtol=0, atol=ATOL)
    np.testing.assert_allclose(new.thetadot, ref_state[:, 1], rtol=0, atol=ATOL)


@pytest.mark.parametrize("seed", [0, 7])
def test_episode_in_lockstep_with_gymnasium(seed):
    """A whole seeded Gymnasium episode (its wrappers and time limit included): before each
    step the JAX state is set to Gymnasium's, then both take the same torque."""
    penv = make_pendulum()
    step = jax.jit(penv.step)
    env = gym.make("Pendulum-v1")
    env.action_space.seed(seed)
    obs_gym, _ = env.reset(seed=seed)
    _, obs = penv.reset_to(*env.unwrapped.state)
    np.testing.assert_allclose(obs, obs_gym, rtol=0, atol=ATOL)
    rng = np.random.default_rng(seed)
    for t in range(penv.max_episode_steps):
        state, _ = penv.reset_to(*env.unwrapped.state, t)
        action = (rng.uniform(-1.5, 1.5, 1) * penv.action_high).astype(np.float32)
        obs_gym, r_gym, term_gym, trunc_gym, _ = env.step(action)
        state, obs, r, term, trunc = step(state, action)
        np.testing.assert_allclose(obs, obs_gym, rtol=0, atol=ATOL)
        np.testing.assert_allclose(r, r_gym, rtol=0, atol=ATOL)
        np.testing.assert_allclose([state.theta, state.thetadot], env.unwrapped.state,
                                   rtol=0, atol=ATOL)
        assert (bool(term), bool(trunc)) == (term_gym, trunc_gym) == (False, t == 199)
    env.close()


def test_float64_matches_gymnasium_to_rounding():
    """In float64 the only differences left are rounding: the arithmetic is Gymnasium's.
    Gymnasium forms the torque terms (``3u``, ``0.001u²``) in the action's float32, so
    agreement stops near float32 rounding of those terms, not at float64's."""
    theta, thetadot, action = _states_and_actions(3, 200)
    env = gym.make("Pendulum-v1")
    env.reset(seed=3)
    ref = [_gym_step(env, theta[i], thetadot[i], action[i]) for i in range(len(theta))]
    env.close()
    with jax.enable_x64(True):
        penv = make_pendulum(dtype=jnp.float64)
        states = PendulumState(jnp.asarray(theta, jnp.float64), jnp.asarray(thetadot, jnp.float64),
                               jnp.zeros(len(theta), jnp.int32))
        new, obs, reward, _, _ = jax.vmap(penv.step)(states, jnp.asarray(action))
        assert reward.dtype == jnp.float64
        np.testing.assert_allclose(reward, [r[1] for r in ref], rtol=0, atol=1e-8)
        np.testing.assert_allclose(new.thetadot, [r[2][1] for r in ref], rtol=0, atol=1e-7)
        np.testing.assert_allclose(new.theta, [r[2][0] for r in ref], rtol=0, atol=1e-8)
        # Gymnasium's observation is float32; ours stays float64.
        np.testing.assert_allclose(obs, np.stack([r[0] for r in ref]), rtol=0, atol=1e-6)


def test_episode_truncates_at_200_and_never_terminates():
    penv = make_pendulum()

    def episode(key):
        state, _ = penv.reset(key)
        actions = jax.random.uniform(key, (penv.max_episode_steps + 1, 1), minval=-2, maxval=2)

        def body(state, action):
            state, _, _, terminated, truncated = penv.step(state, action)
            return state, (terminated, truncated, state.t)

        return jax.lax.scan(body, state, actions)[1]

    terminated, truncated, t = jax.jit(jax.vmap(episode))(jax.random.split(jax.random.key(0), 4))
    assert not terminated.any()
    assert not truncated[:, :199].any() and truncated[:, 199].all()
    assert truncated[:, 200].all()  # stepping past the limit stays truncated, as TimeLimit
    np.testing.assert_array_equal(t[:, 199], 200)


def _ks_uniform(x, low, high):
    """Kolmogorov-Smirnov distance between the sample ``x`` and U(low, high)."""
    cdf = (np.sort(x) - low) / (high - low)
    n = len(x)
    return max(np.max(np.arange(1, n + 1) / n - cdf), np.max(cdf - np.arange(n) / n))


def test_reset_distribution():
    penv = make_pendulum()
    keys = jax.random.split(jax.random.key(1), 4096)
    state, obs = jax.jit(jax.vmap(penv.reset))(keys)
    theta, thetadot = np.asarray(state.theta), np.asarray(state.thetadot)
    assert state.theta.dtype == obs.dtype == jnp.float32 and state.t.dtype == jnp.int32
    pi32 = np.float32(np.pi)
    assert theta.min() >= -pi32 and theta.max() <= pi32
    assert thetadot.min() >= -1.0 and thetadot.max() <= 1.0
    np.testing.assert_array_equal(state.t, 0)
    # Uniform over the whole box (Kolmogorov-Smirnov distance below its 0.1% critical value
    # 1.95/√n), θ and θ̇ uncorrelated.
    assert _ks_uniform(theta, -np.pi, np.pi) < 1.95 / np.sqrt(len(keys))
    assert _ks_uniform(thetadot, -1.0, 1.0) < 1.95 / np.sqrt(len(keys))
    assert abs(np.corrcoef(theta, thetadot)[0, 1]) < 0.05
    # The observation is [cos θ, sin θ, θ̇] of that state.
    np.testing.assert_allclose(obs[:, 0] ** 2 + obs[:, 1] ** 2, 1.0, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.arctan2(obs[:, 1], obs[:, 0]), theta, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(obs[:, 2], thetadot)
    # Keys decide the start: the same key, the same start.
    again, _ = penv.reset(keys[5])
    np.testing.assert_array_equal([again.theta, again.thetadot], [theta[5], thetadot[5]])


def test_eager_jit_vmap_agree():
    penv = make_pendulum()
    theta, thetadot, action = _states_and_actions(5, 12)
    t = np.arange(188, 200, dtype=np.int32)  # the last one reaches the limit
    states = PendulumState(jnp.asarray(theta), jnp.asarray(thetadot), jnp.asarray(t))
    vmapped = jax.jit(jax.vmap(penv.step))(states, jnp.asarray(action))
    jitted = jax.jit(penv.step)
    for i in range(len(theta)):
        state_i, _ = penv.reset_to(theta[i], thetadot[i], t[i])
        eager = penv.step(state_i, action[i])
        jit = jitted(state_i, action[i])
        for e, j, v in zip(jax.tree.leaves(eager), jax.tree.leaves(jit), jax.tree.leaves(vmapped)):
            np.testing.assert_array_equal(v[i], j)
            # Compiled, XLA may fuse θ + θ̇·dt into one rounding (FMA); op by op it rounds
            # twice: an ulp of θ (2e-6 at |θ| < 32), and the same in cos θ and sin θ.
            np.testing.assert_allclose(j, e, rtol=0, atol=4e-6)
    assert vmapped[4].tolist() == [False] * 11 + [True]

    keys = jax.random.split(jax.random.key(2), 4)
    batch = jax.vmap(penv.reset)(keys)
    for i in range(len(keys)):
        for e, j, v in zip(jax.tree.leaves(penv.reset(keys[i])),
                           jax.tree.leaves(jax.jit(penv.reset)(keys[i])), jax.tree.leaves(batch)):
            np.testing.assert_array_equal(j, e)
            np.testing.assert_array_equal(v[i], e)


def test_angle_normalize_matches_gymnasium_over_many_turns():
    x = np.random.default_rng(0).uniform(-100.0, 100.0, 20000).astype(np.float32)
    ref = ((x.astype(np.float64) + np.pi) % (2 * np.pi)) - np.pi
    got = np.asarray(jax.jit(angle_normalize)(jnp.asarray(x)), np.float64)
    assert np.all(np.abs(got) <= np.pi + 1e-6)
    # Equal up to the sign at ±π, which the reward's square does not see.
    np.testing.assert_allclose(got**2, ref**2, rtol=0, atol=2e-6)


@pytest.mark.parametrize("kwargs, field", [
    ({"max_episode_steps": 0}, "max_episode_steps"),
    ({"max_episode_steps": 2.5}, "max_episode_steps"),
    ({"g": float("nan")}, "g"),
])
def test_bad_settings_are_refused(kwargs, field):
    with pytest.raises(ValueError, match=field):
        make_pendulum(**kwargs)
