"""Where a sweep keeps its runs: ``SWEEP_DIR/trials/trial-NNNN/seedS``, one ordinary run
directory per trial and seed, and each trial's summary ``trial.json`` beside them. The
worker writes them, the report reads them; neither needs the other for a path."""

from __future__ import annotations

from pathlib import Path

TRIALS_DIR = "trials"
TRIAL_SUMMARY = "trial.json"


def trial_name(number: int) -> str:
    return f"trial-{number:04d}"


def trial_dir(sweep_dir: str | Path, number: int) -> Path:
    return Path(sweep_dir) / TRIALS_DIR / trial_name(number)


def run_name(number: int, seed: int) -> str:
    """The run of trial ``number`` and ``seed``, relative to ``SWEEP_DIR/trials``."""
    return f"{trial_name(number)}/seed{seed}"


def run_dir(sweep_dir: str | Path, number: int, seed: int) -> Path:
    return Path(sweep_dir) / TRIALS_DIR / run_name(number, seed)
