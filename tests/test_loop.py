import json

import gymnasium as gym
import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.envs import scale_action
from ddpg_jax.loop import train
from ddpg_jax.runlog import read_metrics

TINY = dict(hidden_sizes=(32, 32), buffer_size=5_000, batch_size=32, learning_starts=32,
            eval_every=300, eval_episodes=2, log_every=100)


class RecordingEnv(gym.Env):
    """A 5-step task with asymmetric action bounds that records every action it gets."""

    low = np.array([0.0, -3.0], np.float32)
    high = np.array([1.0, 5.0], np.float32)
    seen: list = []

    def __init__(self, render_mode=None):
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(self.low, self.high, dtype=np.float32)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self.np_random.uniform(-1, 1, 2).astype(np.float32), {}

    def step(self, action):
        RecordingEnv.seen.append(np.array(action))
        self.t += 1
        return np.zeros(2, np.float32), -float(np.sum(action)), False, self.t >= 5, {}


gym.register("RecordingEnv-v0", entry_point=RecordingEnv)


def test_scale_action_maps_unit_box_to_bounds():
    low, high = np.array([-2.0, 0.0]), np.array([2.0, 10.0])
    np.testing.assert_allclose(scale_action(np.array([-1.0, -1.0]), low, high), low)
    np.testing.assert_allclose(scale_action(np.array([1.0, 1.0]), low, high), high)
    np.testing.assert_allclose(scale_action(np.array([0.0, 0.5]), low, high), [0.0, 7.5])


def test_loop_scales_actions_to_each_envs_bounds(tmp_path):
    RecordingEnv.seen = []
    cfg = Config(env_id="RecordingEnv-v0", total_steps=300, warmup_steps=300, eval_every=0,
                 **{k: v for k, v in TINY.items() if k != "eval_every"})
    train(cfg, tmp_path / "run", quiet=True)
    seen = np.array(RecordingEnv.seen[:300])  # training steps (evaluation steps follow)
    assert np.all(seen >= RecordingEnv.low - 1e-6) and np.all(seen <= RecordingEnv.high + 1e-6)
    # Uniform warm-up actions fill the whole box, not a hard-coded [-2, 2].
    np.testing.assert_allclose(seen.min(0), RecordingEnv.low, atol=0.1)
    np.testing.assert_allclose(seen.max(0), RecordingEnv.high, atol=0.15)


@pytest.mark.slow
def test_same_seed_gives_identical_metrics(tmp_path):
    cfg = Config(total_steps=600, seed=3, **TINY)
    train(cfg, tmp_path / "a", quiet=True)
    train(cfg, tmp_path / "b", quiet=True)
    train(cfg.replace(seed=4), tmp_path / "c", quiet=True)
    a = (tmp_path / "a" / "metrics.jsonl").read_bytes()
    assert a == (tmp_path / "b" / "metrics.jsonl").read_bytes()
    assert a != (tmp_path / "c" / "metrics.jsonl").read_bytes()
    assert (tmp_path / "a" / "eval.json").read_bytes() == (tmp_path / "b" / "eval.json").read_bytes()


def test_run_directory_contents(tmp_path):
    cfg = Config(total_steps=600, **TINY)
    result = train(cfg, tmp_path / "run", quiet=True)
    run = tmp_path / "run"
    for name in ("config.json", "metrics.jsonl", "episodes.csv", "eval.json", "checkpoints",
                 "rewards.png", "timing.json"):
        assert (run / name).exists(), name
    assert Config.from_dict(json.loads((run / "config.json").read_text())) == cfg
    records = read_metrics(run)
    kinds = [r["kind"] for r in records]
    assert kinds.count("episode") == 3 and kinds.count("eval") == 3 and kinds.count("train") == 6
    final = json.loads((run / "eval.json").read_text())
    assert final["step"] == 600 and final == {k: v for k, v in result.items() if k in final}
    assert len(final["returns"]) == 2 and 0.0 <= final["pendulum_upright_share"] <= 1.0
    lines = (run / "episodes.csv").read_text().splitlines()
    assert lines[0] == "episode,step,return,length" and len(lines) == 4
    # An existing run is never overwritten by accident.
    with pytest.raises(ValueError, match="already holds a run"):
        train(cfg, run, quiet=True)


def test_mountain_car_gets_env_neutral_metrics(tmp_path):
    cfg = Config(env_id="MountainCarContinuous-v0", total_steps=500, **{**TINY, "eval_every": 250})
    train(cfg, tmp_path / "run", quiet=True)
    final = json.loads((tmp_path / "run" / "eval.json").read_text())
    evals = [r for r in read_metrics(tmp_path / "run") if r["kind"] == "eval"]
    assert not [k for r in (final, *evals) for k in r if k.startswith("pendulum_")]
    assert {"mean_return", "std_return", "mean_length", "convergence_step", "best_mean_return"} <= set(final)
    assert [e["step"] for e in evals] == [0, 250, 500]
    assert 1 <= final["mean_length"] <= 999  # MountainCarContinuous' time limit
    first, best = evals[0]["mean_return"], final["best_mean_return"]
    assert best == max(e["mean_return"] for e in evals)
    if best == first:  # never improved on the untrained policy
        assert final["convergence_step"] is None
    else:  # the first evaluation 90% of the way from the first return to the best
        threshold = first + 0.9 * (best - first)
        reached = [e["step"] for e in evals if e["mean_return"] >= threshold]
        assert final["convergence_step"] == reached[0] > 0


@pytest.mark.slow
def test_pendulum_return_improves(tmp_path):
    """Real training with the default networks: 4 000 steps lift the return far off random."""
    cfg = Config(total_steps=4_000, eval_every=4_000, eval_episodes=5, seed=0)
    train(cfg, tmp_path / "run", quiet=True)
    evals = [r for r in read_metrics(tmp_path / "run") if r["kind"] == "eval"]
    first, last = evals[0]["mean_return"], evals[-1]["mean_return"]
    assert first < -900  # the untrained policy
    assert last > -400 and last > first + 500, (first, last)
