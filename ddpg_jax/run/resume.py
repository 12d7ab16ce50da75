"""Reading a run back for ``--resume``: every check first, then the files cut back.

``read_point`` reads and checks the newest checkpoint of one run against the run's
config (``rule``) and the payload's own consistency (``payload``) and changes no file;
``commit_point`` then cuts the metrics files back to what the checkpoint vouched for and
removes interrupted checkpoint writes. A batch reads every run's point before it commits
any, so a refused resume leaves every file as it was.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from ddpg_jax.checkpoint import CheckpointError, check_checkpoint_dir, remove_temporaries
from ddpg_jax.config import Config
from ddpg_jax.envs import restore_env
from ddpg_jax.run.payload import GYMNASIUM, JAX, OBS_DTYPE, Counters, env_kind, load_payload
from ddpg_jax.run.rule import check_same_run, check_steps, newest_checkpoint
from ddpg_jax.run.rundir import CHECKPOINT_DIR
from ddpg_jax.runlog import rewind


@dataclasses.dataclass
class ResumePoint:
    """A checked checkpoint to continue from."""

    path: Path
    tree: dict[str, Any]  # the payload's arrays (``payload.template``), as numpy
    counters: Counters
    extra: dict[str, Any]  # the header's extra (the environment part, the metrics position)
    hint: str = ""  # names the older checkpoint to fall back on, for error messages


def _other_loop(run_dir: Path, header: dict[str, Any], kind: str) -> str | None:
    """Why the checkpoint is not one this loop continues, or None."""
    extra = header.get("extra") if isinstance(header.get("extra"), dict) else {}
    older = "ondevice" in extra  # the on-device loop's own payload, before the one format
    theirs = JAX if older else env_kind(header)
    if theirs == kind:
        return (f"run_dir={str(run_dir)!r} was written by an older on-device loop, whose "
                "checkpoints this version does not resume; allowed: a new run") if older else None
    if theirs == GYMNASIUM:
        return (f"run_dir={str(run_dir)!r} was trained by the host loop; allowed: ddpg-jax train "
                f"--resume {str(run_dir)!r}")
    return (f"run_dir={str(run_dir)!r} was trained on the device; allowed: ddpg-jax train "
            f"--on-device --resume {str(run_dir.parent)!r} (its batch's directory)")


def read_point(run_dir: Path, config: Config, tmpl: dict[str, Any], kind: str) -> ResumePoint:
    """Reads and checks the newest checkpoint of ``run_dir`` for a run of ``config``;
    changes no file.

    Args:
      run_dir: the run's directory.
      config: the resumed run's config (it may differ in ``rule.RESUME_MUTABLE``).
      tmpl: the payload's shapes (``payload.template``).
      kind: the loop's environment kind (``payload.ENV_KINDS``).

    Raises:
      ValueError: no run to resume, one of another loop, a bad or mismatched checkpoint
        (``CheckpointError``), a ``total_steps`` before its step, or an entry named like
        a checkpoint that is not a file.
    """
    if not run_dir.is_dir():
        raise ValueError(f"run_dir={str(run_dir)!r} does not exist; nothing to resume")
    step, path, header, older = newest_checkpoint(run_dir)
    refused = _other_loop(run_dir, header, kind)
    if refused:
        raise ValueError(refused)
    check_same_run(header["config"], config, path)  # before the arrays: name the field, not a leaf
    try:
        tree, counters, extra = load_payload(path, step, tmpl, kind)
    except CheckpointError as e:
        raise CheckpointError(f"{e}{older}") from None
    check_steps(config.total_steps, step, f"the checkpoint {str(path)!r}")
    check_checkpoint_dir(run_dir / CHECKPOINT_DIR)
    return ResumePoint(path, tree, counters, extra, older)


def restore_gym_env(point: ResumePoint, env: gym.Env, seed: int) -> None:
    """Puts ``env`` where the checkpoint left it, checking a replayed reset against the
    checkpoint's observation."""
    try:
        replayed = restore_env(env, point.extra.get("env"), seed)
    except ValueError as e:
        raise CheckpointError(f"checkpoint {str(point.path)!r} cannot be resumed: {e}{point.hint}") from None
    if replayed is not None and not np.array_equal(np.asarray(replayed, OBS_DTYPE), point.tree["obs"]):
        raise CheckpointError(
            f"checkpoint {str(point.path)!r} cannot be resumed: replaying the environment's "
            f"reset gave another observation{point.hint}"
        )


def commit_point(run_dir: Path, point: ResumePoint) -> None:
    """Cuts the metrics files back to ``point`` and removes interrupted checkpoint writes
    (call it once every check of the resume has passed)."""
    rewind(run_dir, point.extra["metrics"], source=f"checkpoint {str(point.path)!r}")
    remove_temporaries(run_dir / CHECKPOINT_DIR)
