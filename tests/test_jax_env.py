"""The on-device loop knows only the JAX environment interface (``envs.JaxEnv``).

A probe environment whose episodes terminate early, with another time limit than
Pendulum's (``probe_env``), runs through the on-device driver; its episode records
(lengths, returns) and its evaluation are checked against a plain Python
re-computation, and a checkpoint in mid-episode resumes bit for bit.

Covers: ddpg_jax/envs/registry.py, ddpg_jax/ondevice/batch_loop.py
"""

from __future__ import annotations

import numpy as np
import pytest
from probe_env import CONFIG, ENV_ID, TIME_LIMIT, eval_u, python_episodes, terminates_at

from ddpg_jax.envs import extra_metrics
from ddpg_jax.evaluation import evaluate
from ddpg_jax.ondevice.batch import combinations
from ddpg_jax.ondevice.driver import resume_batch, train_runs
from ddpg_jax.runlog import read_metrics


def _episodes(run_dir):
    return [(r["step"], r["return"], r["length"]) for r in read_metrics(run_dir) if r["kind"] == "episode"]


def test_probe_metrics_come_from_its_spec():
    assert list(extra_metrics(ENV_ID)) == ["probe_mean_u"]
    assert list(extra_metrics("Pendulum-v1")) == ["pendulum_upright_share", "pendulum_mean_abs_torque"]
    assert extra_metrics("MountainCarContinuous-v0") == {}


@pytest.mark.slow
def test_episode_records_and_evaluation_of_an_early_terminating_env(tmp_path):
    configs, names = combinations(CONFIG, [0, 1], {})
    results = train_runs(configs, tmp_path / "batch", names, quiet=True)
    for seed, name, result in zip([0, 1], names, results, strict=True):
        run_dir = tmp_path / "batch" / name
        expected = python_episodes(seed, CONFIG.total_steps)
        assert {length for _, _, length in expected} >= {2, 4}  # early ends and truncations
        assert _episodes(run_dir) == expected
        # Each eval episode ends at its termination or the time limit.
        lengths = [min(terminates_at(u), TIME_LIMIT) for u in eval_u(CONFIG.eval_seed, 3)]
        assert min(lengths) < TIME_LIMIT == max(lengths)
        returns = [sum(float(np.float32(u) * t) for t in range(1, n + 1))
                   for u, n in zip(eval_u(CONFIG.eval_seed, 3), lengths, strict=True)]
        evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
        assert [e["step"] for e in evals] == [0, 20, 40, 60]
        for e in evals:
            assert e["mean_length"] == np.mean(lengths)
            assert e["mean_return"] == pytest.approx(np.mean(returns), rel=1e-6)
            assert e["probe_mean_u"] == pytest.approx(np.mean(eval_u(CONFIG.eval_seed, 3)), rel=1e-6)
        # eval.json is Gymnasium's evaluation of the probe; it agrees with the device's.
        assert result["mean_length"] == np.mean(lengths)
        assert result["mean_return"] == pytest.approx(result["device_mean_return"], rel=1e-6)
        host = evaluate(lambda o: np.zeros((len(o), 1), np.float32), ENV_ID, 3, CONFIG.eval_seed)
        assert host["probe_mean_u"] == pytest.approx(e["probe_mean_u"], rel=1e-6)


@pytest.mark.slow
def test_a_checkpoint_in_mid_episode_resumes_bit_for_bit(tmp_path):
    assert 25 not in [end for end, _, _ in python_episodes(3, 60)]  # the checkpoint is mid-episode
    configs, names = combinations(CONFIG.replace(eval_every=0, checkpoint_every=0), [3], {})
    train_runs(configs, tmp_path / "whole", names, quiet=True)
    configs, names = combinations(CONFIG.replace(eval_every=0, total_steps=25, checkpoint_every=25), [3], {})
    train_runs(configs, tmp_path / "parts", names, quiet=True)
    configs, names = resume_batch(tmp_path / "parts", 60, checkpoint_every=0)
    train_runs(configs, tmp_path / "parts", names, resume=True, quiet=True)
    assert _episodes(tmp_path / "parts" / "seed3") == python_episodes(3, 60)
    for f in ("metrics.jsonl", "episodes.csv", "eval.json"):
        assert (tmp_path / "parts" / "seed3" / f).read_bytes() == (tmp_path / "whole" / "seed3" / f).read_bytes(), f


def test_pendulum_metrics_on_the_host_are_its_specs():
    # A constant -1 policy: |torque| is 2 at every step, whichever sign it has.
    result = evaluate(lambda o: -np.ones((len(o), 1), np.float32), "Pendulum-v1", 2, 0)
    assert result["pendulum_mean_abs_torque"] == 2.0
    assert 0.0 <= result["pendulum_upright_share"] < 1.0
