"""The host vector loop: each run of a batch is its single host run (float64, within 1e-9
over whole short runs, on Pendulum and on an environment that terminates early), resumes
bit for bit, and stops alone when it diverges.

Covers: ddpg_jax/vector_loop.py, ddpg_jax/vector_steps.py, ddpg_jax/envs/vector_env.py, ddpg_jax/cli/vector.py
"""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.checkpoint import list_checkpoints, read_header
from ddpg_jax.config import Config
from ddpg_jax.errors import TrainingDiverged
from ddpg_jax.loop import train
from ddpg_jax.ondevice.batch import combinations
from ddpg_jax.runlog import read_metrics
from ddpg_jax.vector_loop import check_vector_memory, resume_vector, train_vector
from ddpg_jax.vector_steps import VectorRuns

EARLY_ID = "VectorEarlyEnd-v0"
TIME_LIMIT = 12


class EarlyEnd(gym.Env):
    """A 1-D walk ``x`` from a random start, pushed by the action and a random kick; it
    terminates once ``|x| > 1`` (before its time limit, often under random actions) and is
    truncated at ``TIME_LIMIT``. Its state is a float array, so it resumes mid-episode."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, render_mode=None):
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state = np.asarray([self.np_random.uniform(-0.5, 0.5), 0.0])
        return self._obs(), {}

    def step(self, action):
        x, t = self.state
        a = float(np.clip(action[0], -1, 1))
        x = x + 0.35 * a + 0.1 * self.np_random.normal()
        self.state = np.asarray([x, t + 1])
        return self._obs(), float(-x * x - 0.1 * a * a), bool(abs(x) > 1), False, {}

    def _obs(self):
        return np.asarray([self.state[0], self.state[1] / 10], np.float32)


gym.register(EARLY_ID, entry_point=EarlyEnd, max_episode_steps=TIME_LIMIT)
OPAQUE_ID = "VectorOpaqueEarlyEnd-v0"


class OpaqueEarlyEnd(EarlyEnd):
    """``EarlyEnd`` whose state cannot be read out (no ``state`` array), as Box2D's."""

    @property
    def state(self):
        return tuple(self._hidden)

    @state.setter
    def state(self, value):
        self._hidden = list(value)


gym.register(OPAQUE_ID, entry_point=OpaqueEarlyEnd, max_episode_steps=TIME_LIMIT)

SMALL = dict(hidden_sizes=(32, 32), batch_size=32, buffer_size=1000, learning_starts=48,
             warmup_steps=48, eval_episodes=2, log_every=10, checkpoint_every=0)
CASES = {
    "Pendulum-v1": Config(env_id="Pendulum-v1", total_steps=210, eval_every=0, **SMALL),
    EARLY_ID: Config(env_id=EARLY_ID, total_steps=120, eval_every=60, **SMALL),
}


def _close(got: float, want: float, tol: float = 1e-9) -> bool:
    return abs(got - want) <= tol * max(1.0, abs(want))


def _same_records(got: Path, want: Path) -> None:
    a, b = read_metrics(got / "metrics.jsonl"), read_metrics(want / "metrics.jsonl")
    assert [(r["kind"], r["step"]) for r in a] == [(r["kind"], r["step"]) for r in b]
    for x, y in zip(a, b, strict=True):
        for k, v in y.items():
            if isinstance(v, float):
                assert _close(x[k], v), (got.name, y["kind"], y["step"], k, x[k], v)
            elif not isinstance(v, list):
                assert x[k] == v, (got.name, k)


def _identical_runs(got: Path, want: Path, names: list[str]) -> None:
    """Each run's records byte for byte, and its final checkpoint's arrays exactly."""
    for name in names:
        for f in ("metrics.jsonl", "episodes.csv", "eval.json"):
            assert (got / name / f).read_bytes() == (want / name / f).read_bytes(), (name, f)
        a, b = _final_arrays(got / name), _final_arrays(want / name)
        assert all(np.array_equal(a[k], b[k]) for k in b if k != "__header__"), name


def _final_arrays(run: Path) -> dict[str, np.ndarray]:
    with np.load(list_checkpoints(run / "checkpoints")[-1][1]) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.slow
@pytest.mark.parametrize("env_id", list(CASES))
def test_each_run_of_a_batch_is_its_single_run_in_float64(env_id, tmp_path):
    configs, names = combinations(CASES[env_id], [0, 1], {"actor_lr": [1e-4, 1e-3]})
    with jax.enable_x64(True):
        train_vector(configs, tmp_path / "vec", names, quiet=True, dtype=jnp.float64)
        for config, name in zip(configs, names, strict=True):
            train(config, tmp_path / "one" / name, quiet=True, dtype=jnp.float64)
    lengths = []
    for name in names:
        vec, one = tmp_path / "vec" / name, tmp_path / "one" / name
        _same_records(vec, one)
        got, want = _final_arrays(vec), _final_arrays(one)
        assert got.keys() == want.keys()
        for k, w in want.items():
            g = got[k]
            if k == "__header__":  # JSON: the counters' wall-clock seconds differ
                continue
            if w.dtype.kind == "f":
                assert np.max(np.abs(g - w), initial=0) <= 1e-9 * max(1.0, np.max(np.abs(w), initial=0)), k
            else:
                assert np.array_equal(g, w), k
        lengths += [r["length"] for r in read_metrics(vec / "metrics.jsonl") if r["kind"] == "episode"]
    if env_id == EARLY_ID:  # both kinds of episode end happened, and were stored apart
        assert min(lengths) < TIME_LIMIT and max(lengths) == TIME_LIMIT, lengths


@pytest.mark.slow
def test_resume_of_a_batch_is_bitwise_and_a_diverged_run_stops_alone(tmp_path):
    base = CASES["Pendulum-v1"].replace(total_steps=160, eval_every=80, checkpoint_every=60)
    configs, names = combinations(base, [0, 1], {})
    train_vector(configs, tmp_path / "whole", names, quiet=True)
    part = [c.replace(total_steps=120) for c in configs]
    train_vector(part, tmp_path / "parts", names, quiet=True)
    again, again_names, mode = resume_vector(tmp_path / "parts", total_steps=160)
    assert again_names == names and mode == "sync"
    train_vector(again, tmp_path / "parts", names, resume=True, quiet=True)
    _identical_runs(tmp_path / "parts", tmp_path / "whole", names)
    # A critic learning rate far too large for one run: it alone is marked and stops.
    wild, wild_names = combinations(base.replace(total_steps=120), [0], {"critic_lr": [1e-3, 1e30]})
    with pytest.raises(TrainingDiverged, match="seed0-critic_lr1e\\+30.*other 1 runs trained"):
        train_vector(wild, tmp_path / "wild", wild_names, quiet=True)
    assert (tmp_path / "wild" / wild_names[1] / "diverged.json").exists()
    assert not (tmp_path / "wild" / wild_names[1] / "eval.json").exists()
    assert json.loads((tmp_path / "wild" / wild_names[0] / "eval.json").read_text())["step"] == 120


def test_a_run_env_snapshots_a_readable_state_itself_and_replays_only_an_opaque_one():
    from ddpg_jax.envs.gym_env import make_env, restore_env
    from ddpg_jax.envs.vector_env import RunEnv

    for env_id, opaque in (("Pendulum-v1", False), (EARLY_ID, False), (OPAQUE_ID, True)):
        env = RunEnv(make_env(env_id)[0], seed=0)
        env.reset(seed=0)
        obs, *_ = env.step(np.full(env.action_space.shape, 0.5, np.float32))
        snap = json.loads(json.dumps(env.snapshot()))
        assert ("actions" in snap, "state" in snap) == (opaque, not opaque), env_id
        if opaque:  # inside the first episode too: the seeded reset is replayed
            assert np.array_equal(restore_env(make_env(env_id)[0], snap, seed=0), obs)


@pytest.mark.slow
def test_an_opaque_environment_checkpoints_mid_episode_and_resumes_bitwise(tmp_path):
    base = CASES[EARLY_ID].replace(env_id=OPAQUE_ID, total_steps=100, eval_every=50, checkpoint_every=35)
    configs, names = combinations(base, [0, 1], {})
    train_vector(configs, tmp_path / "whole", names, quiet=True)
    part = [c.replace(total_steps=70) for c in configs]
    train_vector(part, tmp_path / "parts", names, quiet=True)
    # The checkpoint at step 70 holds, for a run inside an episode, the actions since its
    # reset, which the resume replays.
    extras = [read_header(list_checkpoints(tmp_path / "parts" / n / "checkpoints")[-1][1])["extra"]
              for n in names]
    assert all(e["env_steps"] == 70 for e in extras) and any(e["env"].get("actions") for e in extras)
    again, _, _ = resume_vector(tmp_path / "parts", total_steps=100)
    train_vector(again, tmp_path / "parts", names, resume=True, quiet=True)
    _identical_runs(tmp_path / "parts", tmp_path / "whole", names)


@pytest.mark.slow
def test_a_batch_advances_in_chunks_each_its_own_batch_and_resumes_in_them(tmp_path):
    base = CASES[EARLY_ID].replace(checkpoint_every=60)
    configs, names = combinations(base, [0, 1, 2], {})
    alone = {n: ("first" if i < 2 else "last") for i, n in enumerate(names)}
    train_vector(configs[:2], tmp_path / "first", names[:2], quiet=True)
    train_vector(configs[2:], tmp_path / "last", names[2:], quiet=True)
    part = [c.replace(total_steps=60) for c in configs]
    train_vector(part, tmp_path / "chunked", names, quiet=True, max_runs=2)
    assert json.loads((tmp_path / "chunked" / "vector.json").read_text())["chunks"] == [names[:2], names[2:]]
    again, _, _ = resume_vector(tmp_path / "chunked", total_steps=120)
    train_vector(again, tmp_path / "chunked", names, resume=True, quiet=True)  # the recorded chunks
    for name in names:
        got, want = tmp_path / "chunked" / name, tmp_path / alone[name] / name
        for f in ("metrics.jsonl", "episodes.csv", "eval.json"):
            assert (got / f).read_bytes() == (want / f).read_bytes(), (name, f)
        a, b = _final_arrays(got), _final_arrays(want)
        assert all(np.array_equal(a[k], b[k]) for k in b if k != "__header__"), name
        batch = json.loads((got / "batch.json").read_text())
        assert [r["name"] for r in batch["runs"]] == (names[:2] if alone[name] == "first" else names[2:])
        assert "resumed" not in batch  # the resume kept the chunks: its membership is unchanged
        timing = json.loads((got / "timing.json").read_text())
        assert (timing["runs_in_call"], timing["runs_in_batch"], timing["chunks"]) == (
            2 if alone[name] == "first" else 1, 3, 2)


def test_too_many_runs_for_memory_are_refused_naming_the_field():
    config = Config(buffer_size=1_000_000)  # 40 MB of Pendulum's transitions a run
    with pytest.raises(ValueError, match=r"^buffer_size=1000000 is invalid for 128 runs in one "
                                         r"process.*allowed: a smaller buffer_size, or fewer runs \(--seeds"):
        check_vector_memory(config, 128, 3, 1, available=4 * 2**30)
    check_vector_memory(config, 8, 3, 1, available=4 * 2**30)


@pytest.mark.slow
def test_cli_seeds_on_a_gymnasium_env_stops_on_sigterm_and_each_run_is_a_run(tmp_path, capsys, monkeypatch):
    from ddpg_jax.cli import main

    root = tmp_path / "mc"
    advance = VectorRuns.advance

    def stop_at_70(self):
        done = advance(self)
        if self.step == 70:
            os.kill(os.getpid(), signal.SIGTERM)
        return done

    monkeypatch.setattr(VectorRuns, "advance", stop_at_70)
    args = ["train", "--env-id", "MountainCarContinuous-v0", "--seeds", "0-1", "--run-dir", str(root),
            "--no-progress", "--total-steps", "120", "--eval-every", "0", "--hidden-sizes", "32", "32",
            "--buffer-size", "2000", "--batch-size", "32", "--learning-starts", "64",
            "--eval-episodes", "1", "--checkpoint-every", "60"]
    assert main(args) == 143
    assert f"SIGTERM at step 70; wrote {root / 'seed0'}" in capsys.readouterr().err.replace("checkpoints/step-0000000070.npz", "")
    monkeypatch.setattr(VectorRuns, "advance", advance)
    assert main(["train", "--resume", str(root), "--no-progress"]) == 0
    assert "2 runs in one process (sync vector env)" in capsys.readouterr().out
    assert json.loads((root / "vector.json").read_text())["runs"] == ["seed0", "seed1"]
    for name in ("seed0", "seed1"):
        assert {p.name for p in (root / name).iterdir()} >= {
            "config.json", "batch.json", "metrics.jsonl", "episodes.csv", "checkpoints", "eval.json",
            "rewards.png", "timing.json"}
    assert main(["evaluate", str(root / "seed1"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["returns"] == json.loads(
        (root / "seed1" / "eval.json").read_text())["returns"]
    assert main(["plot", str(root / "seed0"), str(root / "seed1"), "--out", str(tmp_path / "p.png")]) == 0
    assert main(["train", "--resume", str(root), "--tau", "0.1"]) == 2
    assert "--tau cannot change" in capsys.readouterr().err
    assert main(["train", "--resume", str(root / "seed1")]) == 2
    assert f"allowed: ddpg-jax train --resume {str(root)!r}" in capsys.readouterr().err


def test_async_refuses_an_env_registered_at_run_time_and_writes_nothing(tmp_path, capsys):
    from ddpg_jax.cli import main

    assert main(["train", "--env-id", EARLY_ID, "--seeds", "0-1", "--vector", "async",
                 "--run-dir", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "vector='async' is invalid for env_id='VectorEarlyEnd-v0'" in err[0], err
    assert not (tmp_path / "runs").exists()


@pytest.mark.slow
def test_a_host_sweep_trains_a_groups_trials_times_seeds_in_one_process(tmp_path, capsys):
    pytest.importorskip("optuna")
    from ddpg_jax.cli import main

    path = tmp_path / "s.toml"
    path.write_text('[sweep]\ntotal_steps = 100\nloop = "host"\nbatch_trials = 2\nseeds = "0-1"\n'
                    "[base]\neval_every = 0\neval_episodes = 1\nlearning_starts = 48\nbatch_size = 32\n"
                    "hidden_sizes = [32, 32]\n[space]\nactor_lr = [1e-4, 3e-4]\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--dir", str(out), "--no-progress"]) == 0
    assert "training trials 0, 1 (4 runs, host loop)" in capsys.readouterr().err
    for trial in ("trial-0000", "trial-0001"):
        summary = json.loads((out / "trials" / trial / "trial.json").read_text())
        assert summary["status"] == "complete" and summary["batch"]["runs"] == 4
        assert (out / "trials" / trial / "seed1" / "batch.json").exists()
    assert main(["report", str(out)]) == 0


@pytest.mark.slow
def test_async_gives_the_numbers_of_sync(tmp_path):
    base = CASES["Pendulum-v1"].replace(total_steps=80, eval_every=0, checkpoint_every=40)
    configs, names = combinations(base, [0, 1], {})
    for mode in ("sync", "async"):
        train_vector(configs, tmp_path / mode, names, vector=mode, quiet=True)
    for name in names:
        for f in ("metrics.jsonl", "episodes.csv", "eval.json"):
            assert (tmp_path / "async" / name / f).read_bytes() == (tmp_path / "sync" / name / f).read_bytes()
