"""The one rule for ``--resume``, the same for every loop.

A resumed run continues the run in its directory with the config of its newest
checkpoint; the only fields it may change are ``RESUME_MUTABLE``, which decide when to
stop and what to keep on disk, never what the run computes (flags that are not config,
such as the progress bar, are free). It resumes to any ``total_steps`` at or beyond its
checkpoint's step. A run whose newest checkpoint is at its ``total_steps`` but that has
not written all of ``FINAL_FILES`` (it stopped in its final evaluation, or the disk filled
while it wrote them) resumes to finish them; one that has them all has finished.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ddpg_jax.checkpoint import CheckpointError, corrupt, list_checkpoints, read_header
from ddpg_jax.config import Config
from ddpg_jax.run.rundir import CHECKPOINT_DIR, FINAL_FILES

RESUME_MUTABLE = ("total_steps", "checkpoint_every", "keep_checkpoints")


def check_same_run(saved: dict[str, Any], config: Config, path: Path) -> None:
    """Raises unless the checkpoint's config ``saved`` is ``config`` up to ``RESUME_MUTABLE``."""
    try:
        saved_config = Config.from_dict(saved, source="its config")
    except ValueError as e:
        raise corrupt(path, e) from None
    mine, theirs = config.to_dict(), saved_config.to_dict()
    for name in mine:
        if name not in RESUME_MUTABLE and mine[name] != theirs[name]:
            raise CheckpointError(
                f"checkpoint {str(path)!r} was written with another config: "
                f"{name}={theirs[name]!r}, this run has {name}={mine[name]!r}"
            )


def with_changes(config: Config, changes: dict[str, Any]) -> Config:
    """``config`` with the ``RESUME_MUTABLE`` fields of ``changes`` replaced (None: kept).

    Raises:
      ValueError: a change to another field.
    """
    for name, value in changes.items():
        if name not in RESUME_MUTABLE and value is not None:
            raise ValueError(f"{name}={value!r} cannot change on --resume; allowed to change: "
                             f"{', '.join(RESUME_MUTABLE)}")
    return config.replace(**{k: v for k, v in changes.items() if v is not None})


def newest_checkpoint(run_dir: Path) -> tuple[int, Path, dict[str, Any], str]:
    """The newest checkpoint: ``(step, path, header, hint)``; ``hint`` names the older
    checkpoint to fall back on, for error messages."""
    found = list_checkpoints(run_dir / CHECKPOINT_DIR)
    if not found:
        raise ValueError(
            f"run_dir={str(run_dir)!r} holds no checkpoint to resume from "
            f"({CHECKPOINT_DIR}/step-*.npz); allowed: a run directory written by `ddpg-jax train`"
        )
    step, path = found[-1]
    hint = f"; delete it to resume from {found[-2][1].name}" if len(found) > 1 else ""
    try:
        header = read_header(path)
    except CheckpointError as e:
        raise CheckpointError(f"{e}{hint}") from None
    return step, path, header, hint


def resume_config(run_dir: str | Path, changes: dict[str, Any] | None = None) -> Config:
    """The config of the newest checkpoint in ``run_dir`` (what ``--resume`` starts from),
    with ``changes`` (``with_changes``).

    Raises:
      ValueError: no run there, a checkpoint that cannot be read, or a change the rule
        does not allow.
    """
    _, path, header, _ = newest_checkpoint(Path(run_dir))
    try:
        config = Config.from_dict(header["config"], source="its config")
    except ValueError as e:
        raise corrupt(path, e) from None
    return with_changes(config, changes or {})


def finished(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds all of ``FINAL_FILES``."""
    return all((run_dir / name).is_file() for name in FINAL_FILES)


def check_steps(total_steps: int, step: int, where: str) -> None:
    """Raises unless a run at checkpoint step ``step`` may resume to ``total_steps``.

    Args:
      where: what holds the checkpoint, for the message (``"the checkpoint 'PATH'"``).
    """
    if total_steps < step:
        raise ValueError(
            f"total_steps={total_steps} is invalid for --resume: {where} is at step {step}; "
            f"allowed: total_steps >= {step}"
        )


def check_not_finished(run_dirs: Iterable[Path], total_steps: int, step: int, shown: Path) -> None:
    """Raises where the runs are at ``total_steps`` and have written all their outputs."""
    if step == total_steps and all(finished(d) for d in run_dirs):
        raise ValueError(
            f"run_dir={str(shown)!r} has finished its total_steps={total_steps}; "
            "allowed: --resume with a larger --total-steps"
        )
