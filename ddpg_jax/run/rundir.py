"""A run directory's files: what a run writes there, the rule that an earlier run's files
are never replaced by accident, and the lock that keeps a second writer out.

The lock is an advisory ``fcntl.flock`` on ``RUN_DIR/.lock``, held by a training run
from before it touches any file until it has written its last output. The kernel drops
it when the process ends, however it ends (``kill -9`` too), so a lock is never stale.
The file holds the holder's pid, for the message that refuses a second writer. Readers
(``evaluate``, ``plot``) take no lock.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import time
from pathlib import Path

from ddpg_jax.config import Config
from ddpg_jax.errors import RunDirBusy  # noqa: F401 (importable from here too)

RUN_FILES = ("config.json", "metrics.jsonl", "episodes.csv", "eval.json", "checkpoints",
             "checkpoint.npz", "rewards.png", "timing.json", "tensorboard",  # tracking.TENSORBOARD_DIR
             "diverged.json", "batch.json")  # health.DIVERGED_FILE, files.BATCH_FILE
CHECKPOINT_DIR = "checkpoints"
# Written last, in this order: a run that has all of them has finished.
FINAL_FILES = ("eval.json", "rewards.png", "timing.json")
LOCK_FILE = ".lock"


class RunLock:
    """The held lock of a run directory (a context manager; ``release`` drops it)."""

    def __init__(self, path: Path, fd: int):
        self.path, self.fd = path, fd

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)  # closing the last descriptor drops the flock
            self.fd = -1

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_run_dir(run_dir: str | Path, *, create: bool) -> RunLock:
    """Takes the run directory's lock, or refuses at once if another process holds it.

    Args:
      run_dir: the run directory.
      create: create ``run_dir`` (and its parents) if missing; else it must exist.

    Raises:
      RunDirBusy: another process holds the lock (the message names it by pid).
      ValueError: ``run_dir`` is a file, or missing with ``create=False``.
      OSError: the directory or lock file cannot be created (read-only, ...).
    """
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"run_dir={str(run_dir)!r} is a file; allowed: a directory")
    if create:
        run_dir.mkdir(parents=True, exist_ok=True)
    elif not run_dir.is_dir():
        raise ValueError(f"run_dir={str(run_dir)!r} does not exist; nothing to resume")
    path = run_dir / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = _holder(fd)
        os.close(fd)
        raise RunDirBusy(
            f"run_dir={str(run_dir)!r} is in use by another run (pid {holder}); allowed: "
            "wait until it ends, or another run directory"
        ) from None
    except BaseException:
        os.close(fd)
        raise
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return RunLock(path, fd)


def _holder(fd: int, wait: float = 1.0) -> str:
    """The pid in the lock file (the holder writes it just after locking: wait a little)."""
    deadline = time.monotonic() + wait
    while True:
        text = os.pread(fd, 32, 0).decode(errors="replace").strip()
        if text or time.monotonic() > deadline:
            return text or "unknown"
        time.sleep(0.02)


def default_run_dir(config: Config) -> Path:
    """``runs/{env_id}-seed{seed}`` (``{env_id}-pixels-seed{seed}`` from pixels)."""
    return Path("runs") / f"{config.env_id}{'-pixels' if config.pixels else ''}-seed{config.seed}"


def prepare_run_dir(run_dir: str | Path, overwrite: bool) -> Path:
    """Creates ``run_dir``; refuses to touch an earlier run's files unless ``overwrite``."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"run_dir={str(run_dir)!r} is a file; allowed: a directory")
    existing = [name for name in RUN_FILES if (run_dir / name).exists()]
    if existing and not overwrite:
        raise ValueError(
            f"run_dir={str(run_dir)!r} already holds a run ({existing[0]}); "
            "allowed: a new directory, --resume to continue it, or --overwrite"
        )
    for name in existing:
        p = run_dir / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


def final_checkpoint(run_dir: Path) -> tuple[Config, Path]:
    """A finished run's config and its checkpoint at ``total_steps`` (for the commands that
    take a trained policy: ``robustness``, ``export``); reads only ``config.json`` and the
    checkpoints' names.

    Raises:
      ValueError: not a run directory, or no checkpoint at ``total_steps``.
    """
    from ddpg_jax.checkpoint import list_checkpoints

    if not (run_dir / "config.json").is_file():
        raise ValueError(f"run_dir={str(run_dir)!r} is invalid; allowed: a run directory written "
                         "by `ddpg-jax train` (this one holds no config.json)")
    config = Config.from_file(run_dir / "config.json")
    found = list_checkpoints(run_dir / CHECKPOINT_DIR)
    newest = f"its newest is at step {found[-1][0]}" if found else "it holds none"
    if not found or found[-1][0] != config.total_steps:
        raise ValueError(
            f"run_dir={str(run_dir)!r} has no final checkpoint ({CHECKPOINT_DIR}/step-*.npz at "
            f"total_steps={config.total_steps}; {newest}); allowed: a run that finished "
            f"training (ddpg-jax train --resume {str(run_dir)!r} finishes it)")
    return config, found[-1][1]

