"""A run directory's files: what a run writes there, and the rule that an earlier run's
files are never replaced by accident."""

from __future__ import annotations

import shutil
from pathlib import Path

from ddpg_jax.config import Config

RUN_FILES = ("config.json", "metrics.jsonl", "episodes.csv", "eval.json", "checkpoints",
             "checkpoint.npz", "rewards.png", "timing.json")
CHECKPOINT_DIR = "checkpoints"


def default_run_dir(config: Config) -> Path:
    """``runs/{env_id}-seed{seed}``."""
    return Path("runs") / f"{config.env_id}-seed{config.seed}"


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
