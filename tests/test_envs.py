"""Gymnasium environments beyond Pendulum through the host loop.

Any environment with a flat, bounded Box action space trains with its actions scaled
from its own bounds: here a Pendulum whose torque is offered as [0, 3] (asymmetric, not
the ±2 of Pendulum itself), and 1 000-step smoke runs of MountainCarContinuous-v0, and
of BipedalWalker-v3 and HalfCheetah-v5 where their extras are installed (``pip install
-e ".[box2d]"`` / ``".[mujoco]"``). A smoke run checks only that training runs and its
losses and evaluation are finite.

Covers: ddpg_jax/envs/gym_env.py
"""

import json
import math

import gymnasium as gym
import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.loop import train
from ddpg_jax.runlog import read_metrics

SMOKE = dict(total_steps=1_000, hidden_sizes=(64, 64), buffer_size=5_000, batch_size=64,
             learning_starts=256, eval_every=0, eval_episodes=1, log_every=250,
             checkpoint_every=0)


class ShiftedTorque(gym.ActionWrapper):
    """Pendulum with its torque offered as u ∈ [0, 3], mapped to Pendulum's [-2, 2]; it
    records every u it gets."""

    seen: list = []

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.action_space = gym.spaces.Box(0.0, 3.0, (1,), np.float32)

    def action(self, action):
        ShiftedTorque.seen.append(np.array(action))
        return (np.asarray(action, np.float32) / 3.0 * 4.0 - 2.0).astype(np.float32)


def _shifted_pendulum(render_mode=None):
    return ShiftedTorque(gym.make("Pendulum-v1", render_mode=render_mode).env)


gym.register("ShiftedTorquePendulum-v0", entry_point=_shifted_pendulum, max_episode_steps=200)


def _smoke(env_id: str, run_dir, **changes) -> dict:
    config = Config(env_id=env_id, **{**SMOKE, **changes})
    train(config, run_dir, quiet=True, progress=False)
    records = read_metrics(run_dir)
    losses = [r[k] for r in records if r["kind"] == "train" for k in ("critic_loss", "actor_loss", "q_mean")]
    assert len(losses) == 3 * 4 and all(math.isfinite(x) for x in losses), losses
    final = json.loads((run_dir / "eval.json").read_text())
    assert final["step"] == 1_000 and math.isfinite(final["mean_return"])
    return final


@pytest.mark.slow
def test_asymmetric_bounds_scale_from_the_action_space(tmp_path):
    ShiftedTorque.seen = []
    _smoke("ShiftedTorquePendulum-v0", tmp_path / "run", warmup_steps=300)
    seen = np.concatenate(ShiftedTorque.seen[:1_000])
    assert seen.min() >= 0.0 and seen.max() <= 3.0 + 1e-6
    # Warm-up and exploration reach both ends of [0, 3], not of a hard-coded [-2, 2].
    assert seen.min() < 0.1 and seen.max() > 2.9, (seen.min(), seen.max())


@pytest.mark.slow
def test_mountain_car_continuous_smoke(tmp_path):
    _smoke("MountainCarContinuous-v0", tmp_path / "run")


@pytest.mark.slow
def test_bipedal_walker_smoke(tmp_path):
    pytest.importorskip("Box2D", reason='BipedalWalker-v3 needs Box2D: pip install -e ".[box2d]"')
    _smoke("BipedalWalker-v3", tmp_path / "run")


@pytest.mark.slow
def test_a_bipedal_walker_episode_replays_exactly_in_a_fresh_environment():
    """A checkpoint of an opaque Box2D state replays the episode's reset and actions in a
    new environment (``env_snapshot`` with ``actions``). Box2D's results depend on its
    world's history, so the original environment first runs 100 episodes; ``FreshWorld``
    (a new world per reset) makes the replay land where the original is and go on with
    it step for step (without it they part within about 100 steps here)."""
    pytest.importorskip("Box2D", reason='BipedalWalker-v3 needs Box2D: pip install -e ".[box2d]"')
    from ddpg_jax.envs.gym_env import env_snapshot, make_env, restore_env

    env, _ = make_env("BipedalWalker-v3")
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(100):
        for _ in range(2000):
            _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            if terminated or truncated:
                break
        env.reset()
    actions = [(0.05 * np.sin(np.full(4, t / 7))).astype(np.float32) for t in range(140)]
    reset_rng = env.unwrapped.np_random.bit_generator.state
    env.reset()
    for a in actions[:60]:
        obs, *_ = env.step(a)
    snap = json.loads(json.dumps(env_snapshot(env, reset_rng, actions[:60])))
    fresh, _ = make_env("BipedalWalker-v3")
    assert np.array_equal(restore_env(fresh, snap, seed=1), obs)
    for a in actions[60:]:
        want, got = env.step(a), fresh.step(a)
        assert np.array_equal(want[0], got[0]) and want[1:3] == got[1:3]
        if want[2]:
            break


@pytest.mark.slow
def test_half_cheetah_smoke(tmp_path, monkeypatch):
    pytest.importorskip("mujoco", reason='HalfCheetah-v5 needs MuJoCo: pip install -e ".[mujoco]"')
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its warnings to ./MUJOCO_LOG.TXT
    _smoke("HalfCheetah-v5", tmp_path / "run")


@pytest.mark.slow
def test_td3_switches_on_mountain_car(tmp_path):
    _smoke("MountainCarContinuous-v0", tmp_path / "run", twin_critics=True, policy_delay=2,
           target_policy_noise=0.2, critic_layer_norm=True)
