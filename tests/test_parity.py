"""The JAX agent against the PyTorch reference: updates, a training run, the command.

Sizes: the one-update checks use the default networks (256, 256). The 500-update checks
use (64, 64): in float32 the default networks are chaotic over that many updates (torch
float32 against torch float64 alone drifts to ~0.25 after 500), so no two float32
implementations can agree there to 1e-4; (64, 64) stays well-conditioned. The training
runs use (64, 64) to keep the test short.

Covers: ddpg_jax/parity/metrics.py, ddpg_jax/parity/report.py, ddpg_jax/parity/training.py
Covers: ddpg_jax/parity/updates.py
"""

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

# CI sets DDPG_JAX_REQUIRE_TORCH so that a missing torch fails there instead of skipping.
if os.environ.get("DDPG_JAX_REQUIRE_TORCH"):
    import torch
else:
    torch = pytest.importorskip("torch", reason="the parity tests need PyTorch: pip install torch==2.13.0")

from stepping import host_call  # noqa: E402

from ddpg_jax import cli, parity  # noqa: E402
from ddpg_jax.config import Config  # noqa: E402
from ddpg_jax.parity import Draws  # noqa: E402
from ddpg_jax.train_step import train_step_for  # noqa: E402

# Random-action Pendulum data with done = terminated or truncated, so that some targets
# do not bootstrap.
UPDATES = Config(bootstrap_on_truncation=False)
SMALL = UPDATES.replace(hidden_sizes=(64, 64))


def _all_names(report):
    return {r.name for r in report.rows}


def test_difference_is_max_abs_over_max_reference():
    assert parity.difference([1.0, 2.0], [1.0, 4.0]) == (2.0, 0.5)
    assert parity.difference(np.zeros(3), np.zeros(3)) == (0.0, 0.0)
    assert parity.difference([], []) == (0.0, 0.0)
    with pytest.raises(parity.ParityError, match="shapes differ"):
        parity.difference(np.zeros(2), np.zeros(3))


def test_one_update_float32():
    report = parity.compare_updates(UPDATES, steps=1, dtype="float32")
    assert report.ok, parity.format_updates(report)
    assert report.worst(0) <= 1e-6 and report.worst(1) <= 1e-5
    names = _all_names(report)
    for net in ("actor", "critic", "actor_target", "critic_target"):
        for layer in ("fc1", "fc2", "fc3"):
            assert {f"{net}.{layer}.kernel", f"{net}.{layer}.bias"} <= names
    for opt in ("actor_adam", "critic_adam"):
        assert {f"{opt}.count", f"{opt}.mu.fc2.kernel", f"{opt}.nu.fc3.bias"} <= names
    assert {"actor(s)", "critic(s, a)", "critic_loss", "actor_loss", "td_target"} <= names
    # The initial states are equal exactly (the conversion is lossless).
    assert all(r.stages[0] == (0.0, 0.0) for r in report.rows if "." in r.name)


def test_one_update_float64():
    report = parity.compare_updates(UPDATES, steps=1, dtype="float64")
    assert report.worst(0) <= 1e-12 and report.worst(1) <= 1e-12, parity.format_updates(report)
    # float64 stays inside its block.
    assert not jax.config.jax_enable_x64 and jnp.zeros(1).dtype == jnp.float32


# float32 over 500 updates: both sides' float32 kernels are compiled for the host's
# instruction set, so their rounding differs by CPU, and 500 updates amplify it: under
# 1e-4 on an Intel Xeon, 6.0e-3 (SMALL) and 1.1e-3 (SMALL with 3-step returns) on an AMD
# EPYC. On the EPYC under XLA settings that change the kernels (--xla_cpu_max_isa=AVX or
# SSE4_2, --xla_cpu_enable_fast_math, --xla_cpu_use_onednn), SMALL stayed in 6.0e-3 to
# 6.6e-3 and the 3-step variant in 3e-6 to 1.1e-3, with 0 and 1 update under 5e-7. The
# bound after 500 updates stays at 1e-2 (1.5 times the largest), now over every row of the
# report; the strict check is float64's.
FLOAT32_AFTER_500 = 1e-2


def within(report, steps: int, tolerance: float) -> bool:
    """After 0 and 1 updates within parity.TOLERANCES, after ``steps`` within ``tolerance``."""
    bounds = parity.TOLERANCES[report.dtype]
    return (report.worst(0) <= bounds["forward"] and report.worst(1) <= bounds["one"]
            and report.worst(steps) <= tolerance)


@pytest.mark.parametrize("dtype, tolerance", [("float32", FLOAT32_AFTER_500), ("float64", 1e-10)])
@pytest.mark.slow
def test_500_updates(dtype, tolerance):
    report = parity.compare_updates(SMALL, steps=500, dtype=dtype)
    # The whole report (every row at every stage, and the slots drawn) within bounds: in
    # float64 parity.TOLERANCES throughout (``tolerance`` is its "many"); in float32 those
    # at 0 and 1 update, and after 500 FLOAT32_AFTER_500 for the "many" of 1e-4 (above).
    bounded = dataclasses.replace(report, tolerances={**report.tolerances, 500: tolerance})
    assert bounded.ok, parity.format_updates(bounded)


@pytest.mark.slow
def test_recording_step_reports_the_draws_of_the_unchanged_step():
    """The parity side's wrapper re-derives the step's draws from its key: the same
    action as the production step, and the action it reports is explained by them."""
    config = Config(hidden_sizes=(8,), batch_size=4, learning_starts=3, buffer_size=16,
                    noise="gaussian", noise_scale=0.3)
    ts = train_step_for(config, 3, 1)
    host = host_call(ts)
    first_action, recording = parity.recording_step(ts)
    packed = host.pack(np.ones(3), np.zeros(1), -1.0, np.ones(3), False, False, np.ones(3))
    init = jax.jit(ts.init)
    a = jax.jit(host.step)(init(jax.random.PRNGKey(0)), packed)
    b = jax.jit(recording)(init(jax.random.PRNGKey(0)), *packed)
    assert len(a) == len(b) == 3 and isinstance(b[2], Draws)
    np.testing.assert_array_equal(a[1], b[1])  # the same action from the same state

    state = init(jax.random.PRNGKey(1))
    state, action, draws = jax.jit(first_action)(state, np.ones(3, np.float32))
    step, act = jax.jit(recording), jax.jit(ts.agent.act)
    for t in range(1, 6):
        state, action, draws = step(state, *packed)
        if t < config.learning_starts:
            assert (draws.indices == -1).all()
        else:
            assert draws.indices.shape == (4,) and (0 <= draws.indices).all()
            assert (draws.indices < t).all()
        # Gaussian noise: the action is clip(μ(s) + σ · normal) under the updated actor.
        mu = act(state.agent.actor_params, np.ones(3, np.float32))
        np.testing.assert_allclose(action, np.clip(mu + 0.3 * draws.normal, -1, 1), rtol=1e-6)
        assert ((-1 <= draws.uniform) & (draws.uniform < 1)).all()


def test_recorded_uniform_is_the_warm_up_action():
    config = Config(hidden_sizes=(8,), batch_size=4, learning_starts=3, buffer_size=16, warmup_steps=10)
    ts = train_step_for(config, 3, 1)
    first_action, recording = parity.recording_step(ts)
    packed = host_call(ts).pack(np.ones(3), np.zeros(1), -1.0, np.ones(3), False, False, np.ones(3))
    state, action, draws = jax.jit(first_action)(jax.jit(ts.init)(jax.random.PRNGKey(2)), np.ones(3))
    np.testing.assert_array_equal(action, draws.uniform)
    state, action, draws = jax.jit(recording)(state, *packed)
    np.testing.assert_array_equal(action, draws.uniform)


@pytest.mark.slow
def test_training_run_float64_ou_bootstrapping():
    """2 000 Pendulum steps (10 episodes), OU noise, bootstrapping through truncation."""
    config = Config(hidden_sizes=(64, 64), total_steps=2000)
    report = parity.compare_training(config, dtype="float64")
    assert len(report.jax_returns) == len(report.torch_returns) == 10
    assert max(report.episode_rel) <= 1e-3 and report.ok, parity.format_training(report)
    assert max(r.stages[2000][1] for r in report.params) <= 1e-6


@pytest.mark.slow
def test_training_run_float64_gaussian_tutorial_done_and_warmup():
    """The other switches: Gaussian noise, the tutorial's done = terminated or truncated,
    300 warm-up steps of uniform actions."""
    config = Config(hidden_sizes=(64, 64), noise="gaussian", bootstrap_on_truncation=False,
                    warmup_steps=300, learning_starts=256, total_steps=600)
    report = parity.compare_training(config, dtype="float64")
    assert len(report.jax_returns) == 3
    assert report.ok, parity.format_training(report)


@pytest.mark.slow
@pytest.mark.parametrize("decay", [
    # OU noise scaled down to a fifth of its size over the first 500 steps.
    {"noise_decay_steps": 500, "noise_final_fraction": 0.2},
    # Both learning rates scaled down to a fifth over the first 300 updates.
    {"lr_decay_steps": 300, "lr_final_fraction": 0.2},
], ids=["noise", "learning_rates"])
def test_training_run_float64_decaying(decay):
    config = Config(hidden_sizes=(64, 64), total_steps=600, **decay)
    report = parity.compare_training(config, dtype="float64")
    assert len(report.jax_returns) == 3
    assert report.ok, parity.format_training(report)


def test_replayed_draws_catch_an_update_the_jax_step_did_not_do():
    from ddpg_jax import torch_ref

    recorded = [Draws(np.full(4, -1, np.int32), np.zeros(1), np.zeros(1))] * 3
    draws = parity.ReplayedDraws(recorded, torch.float32)
    buffer = torch_ref.ReplayBuffer(10, 1, 1)
    for t in range(5):
        buffer.push([t], [0.0], 0.0, [t], 0.0)
    with pytest.raises(parity.ParityError, match="step 2"):
        draws.indices(2, buffer, 4)
    recorded[1] = Draws(np.array([0, 1, 2, 9], np.int32), np.zeros(1), np.zeros(1))
    with pytest.raises(parity.ParityError, match="5 ready of 5 stored"):
        draws.indices(1, buffer, 4)
    # An n-step item still waiting for its window is not ready either.
    nstep = torch_ref.NStepReplayBuffer(10, 1, 1, n_step=3)
    for t in range(5):
        nstep.push([t], [0.0], 0.0, [t], 0.0, episode_end=False)
    recorded[1] = Draws(np.array([0, 1, 2, 3], np.int32), np.zeros(1), np.zeros(1))
    with pytest.raises(parity.ParityError, match="3 ready of 5 stored"):
        draws.indices(1, nstep, 4)
    np.testing.assert_array_equal(draws.indices(1, buffer, 4).numpy(), [0, 1, 2, 3])


# Prioritized replay with 3-step returns over a ring that wraps (1 000 transitions into
# 700 slots), with the tutorial's done so that some windows end without bootstrapping.
PER = UPDATES.replace(buffer="prioritized", n_step=3, buffer_size=700)
PER_ROWS = {"weights", "td_error", "priorities p^a", "batch reward", "batch discount", "critic_loss"}


@pytest.mark.parametrize("dtype, tolerance", [("float32", 1e-5), ("float64", 1e-12)])
@pytest.mark.slow
def test_one_prioritized_n_step_update(dtype, tolerance):
    """The weighted critic loss, TD errors, weights, n-step targets and the priorities set
    after the update, and the whole state after it, at the default networks."""
    report = parity.compare_updates(PER, steps=1, dtype=dtype)
    assert report.ok and report.worst(1) <= tolerance, parity.format_updates(report)
    assert PER_ROWS <= _all_names(report)
    assert report.draws == 128 and report.slot_mismatches == 0


@pytest.mark.parametrize("config, dtype, steps, tolerance", [
    # float64: 500 updates, the draws of the two implementations identical throughout.
    (PER.replace(hidden_sizes=(64, 64)), "float64", 500, 1e-10),
    # float32 with prioritized replay: 50 updates. Every weight of a batch is divided by
    # that of its lowest-priority item, whose p = |δ| + ε comes from a δ = y - Q that
    # float32 resolves only to ~1e-6 (Q ~ 10-100); from time to time that moves a whole
    # batch's weights (here between updates 75 and 80 of the default-config variant),
    # and later updates carry it on, between torch float32 and torch float64 as well
    # (experiments/parity/per_drift.py).
    (PER.replace(hidden_sizes=(64, 64)), "float32", 50, 1e-4),
    # Uniform 3-step replay has no such feedback: 500 updates in float32.
    (SMALL.replace(n_step=3, buffer_size=700), "float32", 500, FLOAT32_AFTER_500),
])
@pytest.mark.slow
def test_many_replay_updates(config, dtype, steps, tolerance):
    report = parity.compare_updates(config, steps=steps, dtype=dtype)
    assert within(report, steps, tolerance), parity.format_updates(report)
    if config.buffer == "prioritized":
        assert report.draws == steps * config.batch_size
        # float32: a target within rounding of a slot boundary may go either way
        # (parity.SLOT_MISMATCH_SHARE); float64: never here.
        assert report.slot_mismatches <= (0 if dtype == "float64" else report.allowed_mismatches)


@pytest.mark.slow
def test_training_run_float64_prioritized_n_step_wrapping():
    """2 000 Pendulum steps into a ring of 1 500 with prioritized replay, 3-step returns
    and the tutorial's done: new items at the maximum priority as their windows complete,
    the tail flush at each episode end, priority updates after every update, and the
    wrap. Small networks: at (64, 64) the priority feedback amplifies float64 rounding
    itself past 1e-3 within ~800 steps (a 1-ulp change of one torch weight does the same)."""
    config = Config(hidden_sizes=(16, 16), total_steps=2000, buffer="prioritized", n_step=3,
                    buffer_size=1500, bootstrap_on_truncation=False)
    report = parity.compare_training(config, dtype="float64")
    assert len(report.jax_returns) == len(report.torch_returns) == 10
    assert report.ok and max(report.episode_rel) <= 1e-6, parity.format_training(report)
    final = {r.name: r.stages[2000][1] for r in report.params}
    assert "priorities p^a" in final and max(final.values()) <= 1e-5, final


@pytest.fixture
def small_config(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text("hidden_sizes = [16, 16]\nbatch_size = 32\n")
    return path


def test_cli_parity_prints_the_table_and_exits_1_on_a_broken_tolerance(small_config, capsys, monkeypatch):
    monkeypatch.setitem(parity.TOLERANCES, "float32", dict.fromkeys(parity.TOLERANCES["float32"], 0.0))
    assert cli.main(["parity", "--steps", "3", "--config", str(small_config)]) == 1
    out = capsys.readouterr().out
    assert "after 3" in out and "critic.fc1.kernel" in out and "rel = max|jax - torch|" in out
    assert "TOLERANCE BROKEN" in out and "!" in out


@pytest.mark.slow
def test_cli_parity_with_prioritized_n_step_replay(small_config, capsys):
    argv = ["parity", "--steps", "2", "--config", str(small_config), "--buffer", "prioritized", "--n-step", "3"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "prioritized replay (alpha 0.6, beta0 0.4), 3-step returns" in out
    for row in ("weights", "priorities p^a", "td_error", "batch discount"):
        assert f"\n{row} " in out
    assert "prioritized draws: 0 of 64 slots differ" in out and "updates: ok" in out


def test_cli_parity_rejects_bad_arguments(capsys):
    assert cli.main(["parity", "--steps", "0"]) == 2
    assert "steps=0 is invalid" in capsys.readouterr().err
    assert cli.main(["parity", "--n-step", "0"]) == 2
    assert "n_step=0 is invalid" in capsys.readouterr().err
    assert cli.main(["parity", "--dtype", "float16"]) == 2  # one line, no usage block
    assert "invalid choice: 'float16'" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_parity_in_a_subprocess(small_config):
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "ddpg_jax.cli", "parity", "--steps", "2", "--dtype", "float64",
         "--config", str(small_config), "--json"],
        capture_output=True, text=True, timeout=300, check=False,
    )
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["ok"] and report["updates"]["dtype"] == "float64"
    assert report["updates"]["worst_rel"]["2"] <= 1e-10
