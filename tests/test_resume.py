"""Runs that survive: exact resume after a clean stop, SIGINT, SIGTERM and SIGKILL (also
in the middle of a checkpoint write), a non-finite stop that keeps the last good
checkpoint, and bad checkpoints or metrics files refused with one line.

"Exact" is bitwise on CPU: a stopped-and-resumed run writes the same metrics.jsonl,
episodes.csv and eval.json, and ends with the same parameters, optimizer states, buffer
and keys, as one that never stopped. Runs are small (32-32 networks, ~1 200 steps) so
the whole file takes seconds; the 6 000-step default-size comparison is in the README.

Covers: ddpg_jax/console.py
Covers: ddpg_jax/run/load.py, ddpg_jax/run/resume.py
"""

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import ddpg_jax
from ddpg_jax.checkpoint import CheckpointError, list_checkpoints, load_checkpoint, read_header
from ddpg_jax.cli import main
from ddpg_jax.config import Config
from ddpg_jax.evaluation import evaluate
from ddpg_jax.loop import train
from ddpg_jax.run import load_run

ROOT = Path(ddpg_jax.__file__).resolve().parents[1]
TOTAL = 1200
K = 300
CONFIG = Config(
    total_steps=TOTAL, hidden_sizes=(32, 32), buffer_size=2000, batch_size=32,
    learning_starts=64, eval_every=500, eval_episodes=2, log_every=100, checkpoint_every=K,
)
FLAGS = [
    "--hidden-sizes", "32", "32", "--buffer-size", "2000", "--batch-size", "32",
    "--learning-starts", "64", "--eval-every", "500", "--eval-episodes", "2",
    "--log-every", "100", "--checkpoint-every", str(K), "--no-progress",
]


_CACHE: list[Path] = []


@pytest.fixture(scope="module", autouse=True)
def _compilation_cache(tmp_path_factory):
    """A persistent XLA cache shared by this file's subprocesses: on 2 cores each process
    would otherwise spend ~5 s compiling the same eager init ops and train step."""
    _CACHE.append(tmp_path_factory.mktemp("xla-cache"))
    yield
    _CACHE.pop()


def _env():
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    env.pop("XLA_FLAGS", None)
    if _CACHE:
        env.update(
            JAX_COMPILATION_CACHE_DIR=str(_CACHE[-1]),
            JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
            JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0",
        )
    return env


# The CLI with SIGINT and SIGTERM as in a terminal. A shell starts background jobs
# (``cmd &``, ``nohup``) with SIGINT ignored and children inherit that; the training loop
# rightly leaves an ignored signal ignored, so the tests' SIGINT would do nothing.
_CLI = (
    "import signal, sys\n"
    "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
    "signal.signal(signal.SIGTERM, signal.SIG_DFL)\n"
    "from ddpg_jax.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


def _cli(*args, **kw):
    return subprocess.Popen(
        [sys.executable, "-c", _CLI, *args], env=_env(), cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw,
    )


def _wait_for_checkpoint(run_dir: Path, step: int, proc, timeout=120.0) -> None:
    deadline = time.monotonic() + timeout
    while not any(s >= step for s, _ in list_checkpoints(run_dir / "checkpoints")):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.005)


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files if k != "__header__"}


def assert_same_run(a: Path, b: Path) -> None:
    for name in ("metrics.jsonl", "episodes.csv", "eval.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    (sa, pa), (sb, pb) = list_checkpoints(a / "checkpoints")[-1], list_checkpoints(b / "checkpoints")[-1]
    assert sa == sb == TOTAL
    xa, xb = _arrays(pa), _arrays(pb)
    assert xa.keys() == xb.keys()
    for k in xa:
        assert xa[k].dtype == xb[k].dtype and np.array_equal(xa[k], xb[k]), k


def _run(*args, timeout=180) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, *args], env=_env(), cwd=ROOT, capture_output=True,
                          text=True, timeout=timeout)
    return proc


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The run that never stopped (a subprocess, so its compilations fill the cache)."""
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    proc = _run("-m", "ddpg_jax.cli", "train", "--total-steps", str(TOTAL), "--run-dir", str(run_dir), *FLAGS)
    assert proc.returncode == 0, proc.stderr
    return run_dir


@pytest.fixture
def run_copy(reference, tmp_path) -> Path:
    """A copy of the finished reference run (checkpoints at 600, 900, 1200)."""
    run_dir = tmp_path / "run"
    shutil.copytree(reference, run_dir)
    return run_dir


def _files(run_dir: Path) -> dict[str, bytes]:
    """Every file of a run but its lock file (which records the last writer's pid)."""
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*"))
            if p.is_file() and p.name != ".lock"}


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def _stopped_at(err: str, sig: signal.Signals) -> int:
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"ddpg-jax train: interrupted: {sig.name} at step "), err
    return int(line.split(" at step ")[1].split(";")[0])


def _whole(ckpt_dir: Path) -> None:
    for _, path in list_checkpoints(ckpt_dir):
        read_header(path)
        _arrays(path)


@pytest.mark.slow
def test_stop_sigint_double_sigint_then_resume_is_bitwise_identical(reference, tmp_path):
    """A clean stop at 700 steps (mid-episode), resumed towards 1 200; SIGINT at a random
    step: exit 130 with a checkpoint of that step; resumed, a double SIGINT exits at once,
    corrupting nothing; resumed again: the same files and parameters as the run that
    never stopped, bit for bit."""
    run_dir = tmp_path / "run"
    ckpt_dir = run_dir / "checkpoints"
    rng = random.Random()
    proc = _run("-m", "ddpg_jax.cli", "train", "--total-steps", "700", "--run-dir", str(run_dir), *FLAGS)
    assert proc.returncode == 0, proc.stderr
    assert [s for s, _ in list_checkpoints(ckpt_dir)] == [300, 600, 700]
    header = read_header(list_checkpoints(ckpt_dir)[-1][1])
    assert header["extra"]["loop"]["ep_len"] == 100  # stopped mid-episode

    # A far end for the run to be interrupted: on an idle machine 300 steps of these small
    # networks take well under 0.1 s, so with TOTAL the run could end before the signal.
    # The later resumes set TOTAL again (total_steps may change on resume).
    proc = _cli("train", "--resume", str(run_dir), "--total-steps", "100000", "--no-progress")
    _wait_for_checkpoint(run_dir, 900, proc)
    time.sleep(rng.uniform(0.0, 0.01))  # short: the stop must come before TOTAL
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "from step-0000000700.npz (step 700)" in err
    step = _stopped_at(err, signal.SIGINT)
    assert 900 <= step < TOTAL
    assert list_checkpoints(ckpt_dir)[-1][0] == step  # saved where it stopped

    proc = _cli("train", "--resume", str(run_dir), "--total-steps", str(TOTAL), "--no-progress")
    first = proc.stderr.readline()  # printed once the signal handlers are in place
    assert f"from step-{step:010d}.npz (step {step})" in first, first
    proc.send_signal(signal.SIGINT)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    # Still resumable, and the last line says how.
    assert err.strip().splitlines()[-1].endswith(f"continue with: ddpg-jax train --resume {run_dir}"), err
    _whole(ckpt_dir)

    proc = _cli("train", "--resume", str(run_dir), "--total-steps", str(TOTAL), "--no-progress")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert_same_run(reference, run_dir)
    # the final evaluation of the 700-step run is not in the resumed run's records
    evals = [r["step"] for r in map(json.loads, (run_dir / "metrics.jsonl").open()) if r["kind"] == "eval"]
    assert evals == [0, 500, 1000, 1200]


# Kills itself with SIGKILL half-way through writing its second checkpoint's file.
_KILL_IN_WRITE = """
import io, os, signal, sys
import numpy as np
real_savez, calls = np.savez, []
def savez(f, **arrays):
    calls.append(1)
    if len(calls) < 2:
        return real_savez(f, **arrays)
    buf = io.BytesIO()
    real_savez(buf, **arrays)
    f.write(buf.getvalue()[: len(buf.getvalue()) // 2])
    f.flush()
    os.kill(os.getpid(), signal.SIGKILL)
np.savez = savez
from ddpg_jax.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_kill_in_a_checkpoint_write_then_sigterm_then_sigkill(reference, tmp_path):
    """Killed (SIGKILL) while writing a checkpoint: the half-written file is no checkpoint
    and the previous one is whole. Resumed, then SIGTERM at a random step (exit 143);
    resumed, then SIGKILL at a random moment (at most K steps lost); resumed: the same
    run, bit for bit."""
    run_dir = tmp_path / "run"
    ckpt_dir = run_dir / "checkpoints"
    rng = random.Random()
    proc = _run("-c", _KILL_IN_WRITE, "train", "--total-steps", str(TOTAL), "--run-dir",
                str(run_dir), *FLAGS)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert [s for s, _ in list_checkpoints(ckpt_dir)] == [K]
    (tmp,) = ckpt_dir.glob("*.tmp")
    assert tmp.name.startswith(f"step-{2 * K:010d}.npz.")
    load_run(run_dir)  # the previous checkpoint is whole

    # Far ends for the runs to be stopped, so that none can finish first (see the SIGINT
    # test); the last resume runs to TOTAL.
    proc = _cli("train", "--resume", str(run_dir), "--total-steps", "100000", "--no-progress")
    _wait_for_checkpoint(run_dir, 2 * K, proc)
    assert not list(ckpt_dir.glob("*.tmp"))  # the resume cleaned up
    time.sleep(rng.uniform(0.0, 0.01))
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert f"(step {K})" in err
    step = _stopped_at(err, signal.SIGTERM)
    assert list_checkpoints(ckpt_dir)[-1][0] == step
    assert step < 3 * K, "too late for the SIGKILL stage"

    proc = _cli("train", "--resume", str(run_dir), "--total-steps", "100000", "--no-progress")
    _wait_for_checkpoint(run_dir, (step // K + 1) * K, proc)
    time.sleep(rng.uniform(0.0, 0.01))
    proc.kill()
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert (step // K + 1) * K <= list_checkpoints(ckpt_dir)[-1][0] < TOTAL
    _whole(ckpt_dir)

    train(CONFIG, run_dir, resume=True, quiet=True, progress=False)
    assert_same_run(reference, run_dir)


@pytest.mark.slow
def test_non_finite_stops_and_keeps_the_last_good_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    proc = _run("-m", "ddpg_jax.cli", "train", "--run-dir", str(run_dir), "--total-steps", "900",
                *FLAGS, "--critic-lr", "1e30", "--learning-starts", "400")
    assert proc.returncode == 1, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("ddpg-jax train: error: step 400: actor_loss is non-finite"), line
    assert "step-0000000300.npz" in line and "Traceback" not in proc.stderr
    assert [s for s, _ in list_checkpoints(run_dir / "checkpoints")] == [K]
    config, ts, state = load_run(run_dir)  # the last good checkpoint loads and evaluates
    result = evaluate(lambda o: ts.agent.act(state.agent.actor_params, o), config.env_id, 2, 0)
    assert np.isfinite(result["mean_return"])
    assert main(["evaluate", str(run_dir), "--episodes", "1"]) == 0


def _truncate(p: Path):
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _flip(p: Path):
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid: mid + 256] = bytes(b ^ 0xFF for b in data[mid: mid + 256])
    p.write_bytes(bytes(data))


def _version(p: Path):
    arrays = dict(np.load(p))
    header = json.loads(arrays["__header__"].tobytes())
    header["version"] = 99
    arrays["__header__"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    with open(p, "wb") as f:
        np.savez(f, **arrays)


def _pickle(p: Path):
    import pickle

    p.write_bytes(pickle.dumps({"a": 1}))


@pytest.mark.parametrize("damage, reason", [
    (_truncate, "is corrupt or not a ddpg_jax checkpoint"),
    (_flip, "is corrupt or not a ddpg_jax checkpoint"),
    (_pickle, "is corrupt or not a ddpg_jax checkpoint"),
    (_version, "has format version 99"),
])
def test_bad_newest_checkpoint_is_refused_with_one_line(run_copy, capsys, damage, reason):
    newest = list_checkpoints(run_copy / "checkpoints")[-1][1]
    damage(newest)
    before = _files(run_copy)
    for argv in (["train", "--resume", str(run_copy), "--total-steps", "1500", "--no-progress"],
                 ["evaluate", str(run_copy)]):
        assert main(argv) == 2
        line = _error_line(capsys)
        assert str(newest) in line and reason in line, line
    assert _files(run_copy) == before  # nothing half-loaded, nothing touched


def test_resume_with_another_config_names_the_field(run_copy, capsys):
    before = _files(run_copy)
    assert main(["train", "--resume", str(run_copy), "--hidden-sizes", "64", "64"]) == 2
    line = _error_line(capsys)
    assert "was written with another config: hidden_sizes=[32, 32]" in line
    with pytest.raises(CheckpointError, match="another config: gamma"):
        train(CONFIG.replace(gamma=0.9), run_copy, resume=True, quiet=True)
    assert _files(run_copy) == before


def test_resume_with_truncated_metrics_is_refused(run_copy, capsys):
    _truncate(run_copy / "metrics.jsonl")
    before = _files(run_copy)
    assert main(["train", "--resume", str(run_copy), "--total-steps", "1500"]) == 2
    line = _error_line(capsys)
    assert "metrics.jsonl" in line and "is truncated" in line
    assert _files(run_copy) == before


def test_run_dir_is_never_overwritten(run_copy, tmp_path, capsys):
    before = _files(run_copy)
    assert main(["train", "--run-dir", str(run_copy), "--total-steps", "100", *FLAGS]) == 2
    assert "already holds a run" in _error_line(capsys)
    assert main(["train", "--resume", str(run_copy), "--overwrite"]) == 2
    assert "exclude each other" in _error_line(capsys)
    assert main(["train", "--resume", str(tmp_path / "empty")]) == 2
    assert "holds no checkpoint" in _error_line(capsys)
    assert _files(run_copy) == before


def test_checkpoint_holds_the_whole_run(reference):
    path = reference / "checkpoints" / "step-0000000900.npz"  # mid-episode
    header = read_header(path)
    extra = header["extra"]
    assert header["config"] == CONFIG.to_dict()
    assert extra["env_steps"] == 900 and extra["loop"]["step"] == 900
    assert extra["loop"]["ep_len"] == 100 and extra["loop"]["episode"] == 4
    assert [e["step"] for e in extra["loop"]["evals"]] == [0, 500]
    assert {"np_random", "action_space_rng", "state", "elapsed_steps"} <= set(extra["env"])
    assert extra["env"]["elapsed_steps"] == 100
    assert set(extra["metrics"]) == {"metrics.jsonl", "episodes.csv"}
    names = set(_arrays(path))
    for part in ("agent.actor_params", "agent.critic_target", "agent.actor_opt", "buffer.data",
                 "buffer.insert_pos", ".noise", ".key", ".env_steps", ".health", "['action']", "['obs']"):
        assert any(part in n for n in names), part
    config, ts, state = load_run(reference, path)
    assert int(state.env_steps) == 900
    with pytest.raises(CheckpointError):
        load_checkpoint(path, {"x": np.zeros(1)})


@pytest.mark.slow
def test_prioritized_nstep_stop_and_resume_is_bitwise_identical(tmp_path):
    """The sum tree, the β schedule and the n-step windows resume exactly too."""
    config = CONFIG.replace(buffer="prioritized", n_step=3)
    train(config, tmp_path / "straight", quiet=True)
    train(config.replace(total_steps=700), tmp_path / "resumed", quiet=True)  # mid-episode
    train(config, tmp_path / "resumed", resume=True, quiet=True)
    assert_same_run(tmp_path / "straight", tmp_path / "resumed")


@pytest.mark.slow
def test_td3_switches_stop_and_resume_is_bitwise_identical(tmp_path):
    """A state with a second critic, its target and optimizer, the batch norms' running
    statistics (and the optimizer chains of weight decay and clipping) checkpoints, loads
    and resumes exactly."""
    config = CONFIG.replace(twin_critics=True, target_policy_noise=0.2, policy_delay=2,
                            critic_dropout=0.1, critic_layer_norm=True, weight_decay=1e-3,
                            grad_clip_norm=10.0, batch_norm=True)
    train(config, tmp_path / "straight", quiet=True)
    train(config.replace(total_steps=700), tmp_path / "resumed", quiet=True)
    train(config, tmp_path / "resumed", resume=True, quiet=True)
    assert_same_run(tmp_path / "straight", tmp_path / "resumed")
    names = _arrays(list_checkpoints(tmp_path / "straight" / "checkpoints")[-1][1])
    for part in ("critic_opt", "batch_stats.critic_target"):
        assert any(k.startswith(f"['state'].agent.{part}") for k in names), sorted(names)[:5]
    loaded_config, _, state = load_run(tmp_path / "straight")
    assert loaded_config == config
    assert np.shape(state.agent.critic_target["fc1"]["kernel"])[0] == 2  # both critics, stacked
