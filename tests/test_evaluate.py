"""Deterministic evaluation, convergence steps, videos, and the memory checks of an
evaluation.

Covers: ddpg_jax/evaluation.py, ddpg_jax/resources.py
"""

import numpy as np
import pytest

from ddpg_jax.evaluation import convergence_step, evaluate, render_video
from ddpg_jax.stats import first_step_at_or_above


def _zero(obs):
    return np.zeros((obs.shape[0], 1), np.float32)


def test_evaluation_is_deterministic_and_seeded():
    a = evaluate(_zero, "Pendulum-v1", 3, eval_seed=7)
    b = evaluate(_zero, "Pendulum-v1", 3, eval_seed=7)
    c = evaluate(_zero, "Pendulum-v1", 3, eval_seed=8)
    assert a == b and a["returns"] != c["returns"]
    assert a["mean_length"] == 200 and a["pendulum_mean_abs_torque"] == 0.0
    assert a["mean_return"] == pytest.approx(np.mean(a["returns"]))
    # Episode i starts from reset(seed=eval_seed + i): episode 1 of seed 7 is episode 0 of seed 8.
    assert a["returns"][1] == c["returns"][0]


def test_upright_share_and_torque_of_a_bang_bang_policy():
    full = evaluate(lambda o: np.ones((o.shape[0], 1), np.float32), "Pendulum-v1", 2, 0)
    assert full["pendulum_mean_abs_torque"] == pytest.approx(2.0)  # scaled to Pendulum's ±2
    assert 0.0 <= full["pendulum_upright_share"] <= 1.0


def test_convergence_step():
    steps = [0, 1000, 2000, 3000, 4000]
    returns = [-1200.0, -800.0, -300.0, -150.0, -140.0]
    # threshold = -1200 + 0.9 * (-140 + 1200) = -246
    assert convergence_step(steps, returns) == 3000
    assert first_step_at_or_above(steps, returns, -200.0) == 3000
    assert first_step_at_or_above(steps, returns, -100.0) is None
    assert convergence_step([], []) is None
    # Positive returns, and a run whose best evaluation is its first: no convergence step.
    assert convergence_step([0, 100, 200], [10.0, 50.0, 100.0]) == 200
    assert convergence_step([0, 100, 200], [10.0, 96.0, 100.0]) == 100
    assert convergence_step([0, 100, 200], [-5.0, -30.0, -5.0]) is None


def test_other_environments_get_no_pendulum_metrics():
    result = evaluate(_zero, "MountainCarContinuous-v0", 2, 0)
    assert set(result) == {"mean_return", "std_return", "returns", "mean_length"}
    assert result["mean_length"] == 999 and result["mean_return"] == 0.0  # never moves


@pytest.mark.slow
def test_render_gif(tmp_path):
    path = render_video(_zero, "Pendulum-v1", tmp_path / "p.gif", seed=0)
    assert path.stat().st_size > 10_000
    with pytest.raises(ValueError, match="allowed: '.gif' or '.mp4'"):
        render_video(_zero, "Pendulum-v1", tmp_path / "p.avi")


def test_progress_counts_environment_steps():
    seen = []
    result = evaluate(_zero, "Pendulum-v1", 2, eval_seed=0, progress=seen.append)
    assert seen == sorted(seen) and seen[-1] == 400 and len(seen) == 200
    assert result == evaluate(_zero, "Pendulum-v1", 2, eval_seed=0)  # changes nothing


def test_evaluation_memory_estimate(monkeypatch):
    from ddpg_jax import resources
    from ddpg_jax.envs import make_env

    _, spec = make_env("Pendulum-v1")
    monkeypatch.setattr(resources, "available_memory", lambda: 2**33)
    resources.check_eval_resources(10_000, spec)  # MAX_EVAL_EPISODES fits in 8 GiB
    monkeypatch.setattr(resources, "available_memory", lambda: 2**20)
    with pytest.raises(ValueError, match="episodes=100 is invalid: the evaluation would need"):
        resources.check_eval_resources(100, spec)
