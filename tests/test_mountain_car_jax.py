"""The JAX MountainCarContinuous against Gymnasium's ``MountainCarContinuous-v0``: the same
step from the same state (force clip, speed and position clips, the left wall, the goal),
seeded episodes in lockstep, the 999-step limit, the start distribution; jit == vmap; and
a short on-device run whose episodes end at the goal or the limit.

Numbers (float32, measured over the states and episodes below): the observation is
bitwise Gymnasium's in 96% of random steps and otherwise one float32 ulp of the
component's range away at most (1.2e-7 in position, 7.5e-9 in velocity: Gymnasium takes
``cos`` in float64); the reward is within 1.4 float32 ulps of Gymnasium's float64 one
(4e-6 on a step that reaches the goal, where it is near 100); termination agrees on every
step. In float64 the dynamics are within those bounds too (Gymnasium rounds its state and
increments to float32: 6e-8 in position, 4e-9 in velocity) and the reward within a
float64 ulp. Run freely from Gymnasium's start with the same actions, the JAX car stays
within 3e-7 of Gymnasium's in position over a goal-reaching episode (3e-6 over 999 random
steps) and ends on the same step.
"""

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.envs import JAX_ENVS, episode_metrics, make_jax_env
from ddpg_jax.envs.mountain_car_jax import (
    ENV_ID,
    MountainCar,
    MountainCarState,
    eval_starts,
    make_mountain_car,
)
from ddpg_jax.evaluation import evaluate
from ddpg_jax.info import environments
from ddpg_jax.ondevice.batch import combinations
from ddpg_jax.ondevice.driver import train_runs
from ddpg_jax.runlog import read_metrics

F32_LEFT_WALL = np.float32(-1.2)


def _ulp32(x):
    """One float32 ulp at ``|x|``, in float64."""
    return np.spacing(np.abs(np.asarray(x, np.float32))).astype(np.float64)


# One float32 ulp at the largest |position| (1.2) and |velocity| (0.07): near 0 a component
# is the difference of larger terms, and carries their rounding, not an ulp of its own.
OBS_ATOL = _ulp32([1.2, 0.07])


def _assert_obs_close(obs, ref):
    assert np.all(np.abs(obs - ref) <= OBS_ATOL), np.abs(obs - ref).max(axis=0)


def _assert_reward_close(reward, ref):
    """Within 1.5 float32 ulps of Gymnasium's float64 reward: float32 rounds a² and 0.1 a²."""
    assert np.all(np.abs(reward - ref) <= 1.5 * _ulp32(ref)), np.abs(reward - ref).max()


def _states_and_actions(seed, n):
    """Random float32 states over the whole box and forces, a third beyond ±1 so the clip
    is exercised, plus edge states: at and near the left wall moving left, at the right
    edge, on and just short of the goal (moving either way), at ±max speed; ``n >= 10``."""
    rng = np.random.default_rng(seed)
    position = rng.uniform(-1.2, 0.6, n)
    velocity = rng.uniform(-0.07, 0.07, n)
    position[:10] = [-1.2, -1.2, -1.19, 0.6, 0.45, 0.44, 0.46, 0.5, -0.5, -0.5]
    velocity[:10] = [-0.07, 0.0, -0.07, 0.07, 0.0, 0.01, -0.02, 0.07, 0.07, -0.07]
    action = rng.uniform(-2.0, 2.0, (n, 1))
    action[:6, 0] = [-1.0, 1.0, 0.0, 1e3, -1e3, 1.0001]
    return position.astype(np.float32), velocity.astype(np.float32), action.astype(np.float32)


def _gym_steps(position, velocity, action):
    """Gymnasium's step from each float32 state (as Gymnasium holds it after a step):
    ``(obs [n, 2], reward [n] float64, terminated [n])``."""
    env = gym.make(ENV_ID)
    env.reset(seed=0)
    out = []
    for p, v, a in zip(position, velocity, action, strict=True):
        env.unwrapped.state = np.array([p, v], np.float32)
        obs, reward, terminated, truncated, _ = env.unwrapped.step(a)
        assert not truncated
        out.append((obs, reward, terminated))
    env.close()
    return (np.stack([o[0] for o in out]).astype(np.float64), np.array([o[1] for o in out]),
            np.array([o[2] for o in out]))


def _jax_steps(position, velocity, action, dtype):
    env = make_mountain_car(dtype=dtype)
    states = MountainCarState(jnp.asarray(position, dtype), jnp.asarray(velocity, dtype),
                              jnp.zeros(len(position), jnp.int32))
    new, obs, reward, terminated, truncated = jax.jit(jax.vmap(env.step))(states, jnp.asarray(action))
    assert obs.dtype == reward.dtype == new.position.dtype == dtype
    assert not truncated.any()
    np.testing.assert_array_equal(new.t, 1)
    return np.asarray(obs, np.float64), np.asarray(reward, np.float64), np.asarray(terminated)


def test_constants_match_gymnasium():
    env = gym.make(ENV_ID)
    car = make_mountain_car()
    assert isinstance(car, MountainCar)
    assert car.obs_dim == env.observation_space.shape[0] == 2
    assert car.act_dim == env.action_space.shape[0] == 1
    np.testing.assert_array_equal(car.action_low, env.action_space.low)
    np.testing.assert_array_equal(car.action_high, env.action_space.high)
    assert car.action_low.dtype == env.action_space.dtype == np.float32
    assert car.max_episode_steps == env.spec.max_episode_steps == 999
    u = env.unwrapped
    assert (u.min_position, u.max_position, u.max_speed, u.goal_position, u.goal_velocity,
            u.power) == (-1.2, 0.6, 0.07, 0.45, 0, 0.0015)
    env.close()
    spec = make_jax_env(ENV_ID).spec
    assert ENV_ID in JAX_ENVS and spec.env_id == ENV_ID and spec.extra_metrics == {}
    # What `ddpg-jax info` lists (a test's probe environment may be registered beside them).
    assert environments()["device loop"][:2] == ["Pendulum-v1", ENV_ID]
    assert (spec.obs_dim, spec.act_dim, spec.max_episode_steps) == (2, 1, 999)


@pytest.mark.parametrize("seed", [0, 1])
def test_step_matches_gymnasium_from_random_states(seed):
    position, velocity, action = _states_and_actions(seed, 4000)
    ref_obs, ref_reward, ref_terminated = _gym_steps(position, velocity, action)
    # The states exercise the goal (reached, and passed while moving left) and the wall.
    assert 50 < ref_terminated.sum() < len(position) // 2
    assert ((ref_obs[:, 0] >= 0.45) & ~ref_terminated).any()
    assert (ref_obs[:, 0] == F32_LEFT_WALL).sum() > 10
    assert np.all(ref_obs[ref_obs[:, 0] == F32_LEFT_WALL, 1] >= 0)
    obs, reward, terminated = _jax_steps(position, velocity, action, jnp.float32)
    np.testing.assert_array_equal(terminated, ref_terminated)
    # Terminated exactly where the car is at the goal, moving right or at rest.
    np.testing.assert_array_equal(terminated, (obs[:, 0] >= np.float32(0.45)) & (obs[:, 1] >= 0))
    _assert_obs_close(obs, ref_obs)
    assert np.mean(np.all(obs == ref_obs, axis=1)) > 0.9
    _assert_reward_close(reward, ref_reward)
    # The +100 is on the goal steps only; the cost is of the action as given, clipped or not.
    a = action[:, 0].astype(np.float64)
    small = np.abs(a) <= 2  # not the edge forces of 1e3, whose cost float32 rounds coarsely
    np.testing.assert_allclose((reward + 0.1 * a**2)[small],
                               np.where(ref_terminated, 100.0, 0.0)[small], rtol=0, atol=4e-6)


def test_float64_matches_gymnasium_to_float32_rounding():
    """In float64 the dynamics differ from Gymnasium's only by its float32 state and
    increments (within an ulp of float32), and the reward, which Gymnasium forms in
    float64, by at most a float64 ulp."""
    position, velocity, action = _states_and_actions(2, 3000)
    ref_obs, ref_reward, ref_terminated = _gym_steps(position, velocity, action)
    with jax.enable_x64(True):
        obs, reward, terminated = _jax_steps(position, velocity, action, jnp.float64)
    np.testing.assert_array_equal(terminated, ref_terminated)
    _assert_obs_close(obs, ref_obs)
    assert np.all(np.abs(reward - ref_reward) <= np.spacing(np.abs(ref_reward)))


def _bang_bang(rng, obs):
    """Full force along the velocity (right from rest), scaled by U(0.5, 1.5) so that the
    clip and the cost of an unclipped action are exercised: it reaches the goal in ~110
    steps, touching the left wall on the way."""
    return (np.where(obs[1] >= 0, 1.0, -1.0) * rng.uniform(0.5, 1.5, 1)).astype(np.float32)


def _random_force(rng, obs):
    return rng.uniform(-1.5, 1.5, 1).astype(np.float32)


def _lockstep(seed, policy):
    """A seeded Gymnasium episode (wrappers and time limit included); before each step the
    JAX state is set to Gymnasium's, and a second JAX car runs freely from the same start;
    all take the same action. Returns per step (gym obs, lockstep obs, free obs, gym
    reward, lockstep reward, flags of each)."""
    car = make_mountain_car()
    step = jax.jit(car.step)
    env = gym.make(ENV_ID)
    obs_gym, _ = env.reset(seed=seed)
    free, obs = car.reset_to(*env.unwrapped.state)
    np.testing.assert_array_equal(obs, obs_gym)
    rng = np.random.default_rng(seed)
    rows, t, done = [], 0, False
    while not done:
        state, _ = car.reset_to(*env.unwrapped.state, t)
        action = policy(rng, obs_gym)
        obs_gym, r_gym, term_gym, trunc_gym, _ = env.step(action)
        _, obs, r, term, trunc = step(state, action)
        free, free_obs, _, free_term, free_trunc = step(free, action)
        rows.append((obs_gym, np.asarray(obs), np.asarray(free_obs), r_gym, float(r),
                     (term_gym, trunc_gym), (bool(term), bool(trunc)), (bool(free_term), bool(free_trunc))))
        done, t = term_gym or trunc_gym, t + 1
    env.close()
    return [np.array(col) for col in zip(*rows, strict=True)]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_goal_reaching_episode_in_lockstep_with_gymnasium(seed):
    obs_gym, obs, free_obs, r_gym, r, flags_gym, flags, free_flags = _lockstep(seed, _bang_bang)
    n = len(r_gym)
    assert 100 < n < 120 and (obs_gym[:, 0] == F32_LEFT_WALL).any()  # the wall, then the goal
    np.testing.assert_array_equal(flags, flags_gym)
    np.testing.assert_array_equal(free_flags, flags_gym)  # the free car too ends on that step
    assert flags[-1].tolist() == [True, False] and not flags[:-1].any()
    _assert_obs_close(obs, obs_gym)
    _assert_reward_close(r, r_gym)
    assert 99.7 < r[-1] < 100 and np.all(r[:-1] < 0)
    np.testing.assert_allclose(free_obs, obs_gym, rtol=0, atol=1e-6)


def test_random_episode_in_lockstep_truncates_at_999():
    obs_gym, obs, free_obs, r_gym, r, flags_gym, flags, free_flags = _lockstep(0, _random_force)
    assert len(r_gym) == 999
    np.testing.assert_array_equal(flags, flags_gym)
    np.testing.assert_array_equal(free_flags, flags_gym)
    assert flags[-1].tolist() == [False, True] and not flags[:-1].any()
    _assert_obs_close(obs, obs_gym)
    _assert_reward_close(r, r_gym)
    np.testing.assert_allclose(free_obs, obs_gym, rtol=0, atol=1e-5)


def test_jax_episodes_end_only_at_the_goal_or_the_limit():
    car = make_mountain_car()
    steps = car.max_episode_steps + 1

    def episode(key, push):
        """A policy that pushes along the velocity with probability ``push`` each step,
        else a random force."""
        state, _ = car.reset(key)
        keys = jax.random.split(key, steps)

        def body(state, k):
            k_push, k_force = jax.random.split(k)
            random_force = jax.random.uniform(k_force, (1,), minval=-1, maxval=1)
            along = jnp.where(state.velocity >= 0, 1.0, -1.0)[None]
            action = jnp.where(jax.random.uniform(k_push) < push, along, random_force)
            state, obs, reward, terminated, truncated = car.step(state, action)
            return state, (obs, reward, terminated, truncated)

        return jax.lax.scan(body, state, keys)[1]

    keys = jax.random.split(jax.random.key(0), 8)
    push = jnp.array([0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.9, 0.8])
    obs, reward, terminated, truncated = jax.jit(jax.vmap(episode))(keys, push)
    goal = (obs[..., 0] >= 0.45) & (obs[..., 1] >= 0)
    first_goal = np.argmax(np.asarray(goal), axis=1)
    assert not goal[:4].any() and goal[4:].any(axis=1).all()
    for i in range(8):  # up to the episode's first end: ended where and only where the car was at the goal
        end = first_goal[i] if goal[i].any() else steps
        np.testing.assert_array_equal(terminated[i, :end + 1], goal[i, :end + 1])
        assert np.all(reward[i, :end] <= 0) and (end == steps or reward[i, end] >= 99.9 - 1e-5)
    assert not truncated[:, :998].any() and truncated[:, 998:].all()


def _ks_uniform(x, low, high):
    """Kolmogorov-Smirnov distance between the sample ``x`` and U(low, high)."""
    cdf = (np.sort(x) - low) / (high - low)
    n = len(x)
    return max(np.max(np.arange(1, n + 1) / n - cdf), np.max(cdf - np.arange(n) / n))


def test_reset_distribution_and_evaluation_starts():
    car = make_mountain_car()
    keys = jax.random.split(jax.random.key(1), 4096)
    state, obs = jax.jit(jax.vmap(car.reset))(keys)
    position = np.asarray(state.position)
    assert state.position.dtype == obs.dtype == jnp.float32 and state.t.dtype == jnp.int32
    assert position.min() >= np.float32(-0.6) and position.max() <= np.float32(-0.4)
    assert _ks_uniform(position, -0.6, -0.4) < 1.95 / np.sqrt(len(keys))
    np.testing.assert_array_equal(state.velocity, 0)
    np.testing.assert_array_equal(state.t, 0)
    np.testing.assert_array_equal(obs, np.stack([state.position, state.velocity], -1))
    # The evaluation starts are Gymnasium's reset(seed=eval_seed + i), through reset_to.
    starts = eval_starts(3, 5)
    spec = make_jax_env(ENV_ID).spec
    for i, start in enumerate(starts):
        obs_gym, _ = gym.make(ENV_ID).reset(seed=5 + i)
        np.testing.assert_array_equal(spec.reset_to_start(start)[1], obs_gym)
    np.testing.assert_array_equal(starts[:, 1], 0)


def test_jit_equals_vmap_bitwise():
    car = make_mountain_car()
    position, velocity, action = _states_and_actions(5, 12)
    t = np.arange(987, 999, dtype=np.int32)  # the last one reaches the limit
    states = MountainCarState(jnp.asarray(position), jnp.asarray(velocity), jnp.asarray(t))
    vmapped = jax.jit(jax.vmap(car.step))(states, jnp.asarray(action))
    jitted = jax.jit(car.step)
    for i in range(len(position)):
        state_i, _ = car.reset_to(position[i], velocity[i], t[i])
        eager = car.step(state_i, action[i])
        for e, j, v in zip(jax.tree.leaves(eager), jax.tree.leaves(jitted(state_i, action[i])),
                           jax.tree.leaves(vmapped), strict=True):
            np.testing.assert_array_equal(v[i], j)
            # Compiled, XLA may fuse the force and gravity terms into one rounding (FMA).
            np.testing.assert_allclose(j, e, rtol=0, atol=2e-7)
    assert vmapped[4].tolist() == [False] * 11 + [True]
    assert vmapped[3].any()  # a goal among the edge states
    keys = jax.random.split(jax.random.key(2), 4)
    batch = jax.vmap(car.reset)(keys)
    for i in range(len(keys)):
        for e, j, v in zip(jax.tree.leaves(car.reset(keys[i])),
                           jax.tree.leaves(jax.jit(car.reset)(keys[i])), jax.tree.leaves(batch)):
            np.testing.assert_array_equal(j, e)
            np.testing.assert_array_equal(v[i], e)


@pytest.mark.parametrize("kwargs, field", [
    ({"max_episode_steps": 0}, "max_episode_steps"),
    ({"max_episode_steps": 2.5}, "max_episode_steps"),
    ({"goal_velocity": float("inf")}, "goal_velocity"),
])
def test_bad_settings_are_refused(kwargs, field):
    with pytest.raises(ValueError, match=field):
        make_mountain_car(**kwargs)


def test_host_evaluation_of_an_environment_without_extra_metrics():
    assert episode_metrics({}, [], []) == {}
    result = evaluate(lambda obs: np.ones((len(obs), 1), np.float32), ENV_ID, 2, 0)
    assert set(result) == {"mean_return", "std_return", "returns", "mean_length"}
    assert result["mean_length"] == 999.0  # full force right never climbs the hill


def _check_episode_records(records):
    """Each episode ends at the goal (length <= 999, return 100 minus its costs, above 0)
    or at the limit (length 999, return minus its costs, at most 0); the records' steps
    add up their lengths. Returns (goals, limits)."""
    episodes = [r for r in records if r["kind"] == "episode"]
    assert np.cumsum([e["length"] for e in episodes]).tolist() == [e["step"] for e in episodes]
    goals = [e for e in episodes if e["return"] > 0]
    limits = [e for e in episodes if e["return"] <= 0]
    for e in goals:
        assert 1 <= e["length"] <= 999 and 100 - 0.1 * e["length"] <= e["return"] <= 100
    for e in limits:
        assert e["length"] == 999 and e["return"] >= -0.1 * 999 - 1e-3
    return len(goals), len(limits)


@pytest.mark.slow
def test_on_device_runs_end_episodes_at_the_goal_or_the_limit(tmp_path):
    config = Config(env_id=ENV_ID, total_steps=3000, hidden_sizes=(32, 32), buffer_size=3000,
                    batch_size=32, learning_starts=64, eval_every=0, eval_episodes=2,
                    log_every=1000, checkpoint_every=0)
    configs, names = combinations(config, [0, 1], {})
    results = train_runs(configs, tmp_path, names, quiet=True)
    counts = [_check_episode_records(read_metrics(tmp_path / name)) for name in names]
    assert sum(g for g, _ in counts) >= 1 and sum(n for _, n in counts) >= 1, counts
    for result in results:  # the device's evaluation on Gymnasium's starts agrees with Gymnasium's
        assert result["mean_length"] <= 999
        assert result["mean_return"] == pytest.approx(result["device_mean_return"], rel=1e-3, abs=1e-4)
