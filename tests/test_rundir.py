"""One writer per run directory: a second ``train`` into a running run's directory (a new
run, ``--resume`` or ``--overwrite``) is refused with one line naming the holder's pid,
and the run that holds the lock writes the same files as a run alone. ``kill -9``
leaves no stale lock.

The holder is made to wait just after it takes the lock (until the test lets it go), so
that "at once" does not depend on how fast each process starts.
"""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import ddpg_jax
from ddpg_jax.config import Config
from ddpg_jax.loop import train
from ddpg_jax.run.rundir import LOCK_FILE, RunDirBusy, lock_run_dir

ROOT = Path(ddpg_jax.__file__).resolve().parents[1]
TOTAL = 600
CONFIG = Config(total_steps=TOTAL, hidden_sizes=(16, 16), buffer_size=1000, batch_size=16,
                learning_starts=32, eval_every=300, eval_episodes=1, log_every=100,
                checkpoint_every=300)
FLAGS = ["--hidden-sizes", "16", "16", "--buffer-size", "1000", "--batch-size", "16",
         "--learning-starts", "32", "--eval-every", "300", "--eval-episodes", "1",
         "--log-every", "100", "--checkpoint-every", "300", "--no-progress"]
FILES = ("config.json", "metrics.jsonl", "episodes.csv", "eval.json")

# The CLI, waiting after it has taken the run directory's lock until the file GO exists.
_HOLD = """
import pathlib, sys, time
import ddpg_jax.loop as loop
real = loop.lock_run_dir
def lock_run_dir(run_dir, **kw):
    lock = real(run_dir, **kw)
    go = pathlib.Path(sys.argv[1])
    while not go.exists():
        time.sleep(0.01)
    return lock
loop.lock_run_dir = lock_run_dir
from ddpg_jax.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """The children's environment, with a shared persistent XLA cache (2 cores)."""
    cache = tmp_path_factory.mktemp("xla-cache")
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT),
               JAX_COMPILATION_CACHE_DIR=str(cache),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0",
               JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    env.pop("XLA_FLAGS", None)
    return env


@pytest.fixture(scope="module")
def alone(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("alone") / "run"
    train(CONFIG, run_dir, quiet=True, progress=False)
    return run_dir


def _start(env, go: Path, *args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _HOLD, str(go), "train", *map(str, args)],
                            env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


def _refused(proc: subprocess.Popen, run_dir: Path, holder: int) -> None:
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert f"run_dir={str(run_dir)!r} is in use by another run (pid {holder})" in lines[0], err


def _wait_locked(run_dir: Path, proc: subprocess.Popen, timeout=120.0) -> None:
    """Until ``proc`` holds the lock (its pid is in the lock file)."""
    deadline = time.monotonic() + timeout
    lock = run_dir / LOCK_FILE
    while not (lock.exists() and lock.read_text().strip() == str(proc.pid)):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the run never took the lock"
        time.sleep(0.01)


def _same_files(a: Path, b: Path) -> None:
    for name in FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.mark.slow
def test_two_runs_started_at_once_into_one_directory(env, alone, tmp_path):
    run_dir, go = tmp_path / "run", tmp_path / "go"
    procs = [_start(env, go, "--run-dir", run_dir, "--total-steps", TOTAL, *FLAGS) for _ in range(2)]
    deadline = time.monotonic() + 180
    while all(p.poll() is None for p in procs):  # the one without the lock ends on its own
        assert time.monotonic() < deadline, "neither run was refused"
        time.sleep(0.01)
    (loser,) = [p for p in procs if p.poll() is not None]
    (winner,) = [p for p in procs if p is not loser]
    _refused(loser, run_dir, winner.pid)
    go.touch()
    _, err = winner.communicate(timeout=180)
    assert winner.returncode == 0, err
    _same_files(alone, run_dir)


@pytest.mark.slow
def test_resume_or_overwrite_of_a_running_run_is_refused(env, alone, tmp_path):
    run_dir, go = tmp_path / "run", tmp_path / "go"
    train(CONFIG.replace(total_steps=300), run_dir, quiet=True, progress=False)
    holder = _start(env, go, "--resume", run_dir, "--total-steps", TOTAL, "--no-progress")
    _wait_locked(run_dir, holder)
    for args in (["--resume", run_dir, "--total-steps", TOTAL],
                 ["--run-dir", run_dir, "--overwrite", "--total-steps", TOTAL, *FLAGS]):
        proc = subprocess.Popen([sys.executable, "-m", "ddpg_jax.cli", "train", *map(str, args)],
                                env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        _refused(proc, run_dir, holder.pid)
    with pytest.raises(RunDirBusy, match=f"pid {holder.pid}"):
        train(CONFIG, run_dir, resume=True, quiet=True)
    go.touch()
    _, err = holder.communicate(timeout=180)
    assert holder.returncode == 0, err
    _same_files(alone, run_dir)


def test_kill_9_leaves_no_stale_lock(env, tmp_path):
    run_dir, go = tmp_path / "run", tmp_path / "go"
    holder = _start(env, go, "--run-dir", run_dir, "--total-steps", TOTAL, *FLAGS)
    _wait_locked(run_dir, holder)
    with pytest.raises(RunDirBusy):
        lock_run_dir(run_dir, create=False)
    holder.send_signal(signal.SIGKILL)
    holder.communicate(timeout=60)
    with lock_run_dir(run_dir, create=False) as lock:  # the kernel dropped it
        assert (run_dir / LOCK_FILE).read_text().strip() == str(os.getpid())
        with pytest.raises(RunDirBusy, match=f"pid {os.getpid()}"):  # one holder per process too
            lock_run_dir(run_dir, create=False)
    lock.release()  # twice is harmless
