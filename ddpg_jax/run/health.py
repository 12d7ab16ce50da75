"""A run's health: where a train state first went non-finite, and the one
``TrainingDiverged`` every loop raises for it.

The train step records, per ``HEALTH_FIELDS`` entry, the first env step at which that
value went non-finite (0: never). A loop reads it where it syncs with the device anyway,
with a scan of the parameters, which the record does not cover. A run of a batch that
diverges is marked by ``DIVERGED_FILE`` in its directory (where, why, its last good
checkpoint) while the batch's other runs go on; ``--resume`` leaves it out.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ddpg_jax.atomic import write_atomic
from ddpg_jax.errors import TrainingDiverged
from ddpg_jax.train_step import HEALTH_FIELDS, TrainState

ADVICE = "a smaller actor_lr / critic_lr usually helps"
DIVERGED_FILE = "diverged.json"

__all__ = ["ADVICE", "DIVERGED_FILE", "TrainingDiverged", "check_health", "divergence",
           "diverged_message", "non_finite_parts", "read_diverged", "write_diverged"]


def non_finite_parts(state: TrainState) -> list[str]:
    """The parts of ``state.agent`` (``actor_params``, ``critic_opt``, ...) that hold a
    non-finite value; read on the host (zero-copy on CPU, no compilation)."""
    return [name for name, part in state.agent._asdict().items()
            if not all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(part))]


def divergence(state: TrainState, step: int, scan_parameters: bool = True) -> tuple[int, str] | None:
    """``(env step, what)`` of the first non-finite value in ``state`` (one run, no batch
    axis), or None where all is finite.

    Args:
      state: the run's train state, on the host or the device.
      step: the env step of the check (named where only the parameter scan finds it).
      scan_parameters: also scan every parameter and optimizer leaf.
    """
    health = np.asarray(state.health)
    first = {k: int(v) for k, v in zip(HEALTH_FIELDS, health, strict=True) if v}
    if first:
        name = min(first, key=first.get)
        return first[name], f"{name} is non-finite"
    if scan_parameters:
        bad = non_finite_parts(state)
        if bad:
            return step, f"{bad[0]} hold non-finite values (found at the check)"
    return None


def diverged_message(where: int, what: str, kept: Path | None, run: str | None = None) -> str:
    """``[run NAME: ]step N: WHAT; training stopped, ...`` naming the last good checkpoint
    only where one was written."""
    prefix = f"run {run}: " if run else ""
    saved = f"the last good checkpoint is {kept}" if kept else "no checkpoint was written"
    return f"{prefix}step {where}: {what}; training stopped, {saved}"


def check_health(state: TrainState, step: int, kept: Path | None, run: str | None = None,
                 scan_parameters: bool = True) -> None:
    """Raises ``TrainingDiverged`` where ``divergence`` finds something.

    Args:
      state, step, scan_parameters: as ``divergence``.
      kept: the run's last good checkpoint (None: none was written).
      run: the run's name, for a message about one run of a batch.
    """
    found = divergence(state, step, scan_parameters)
    if found is not None:
        raise TrainingDiverged(f"{diverged_message(*found, kept, run)} ({ADVICE})")


def write_diverged(run_dir: Path, where: int, what: str, found_at: int, kept: Path | None) -> None:
    """Marks ``run_dir`` as a run that diverged at env step ``where`` (found at the check
    of step ``found_at``); ``kept`` is its last good checkpoint (None: none)."""
    record = {"step": where, "reason": what, "found_at_step": found_at,
              "last_good_checkpoint": None if kept is None else str(kept), "advice": ADVICE}
    write_atomic(run_dir / DIVERGED_FILE, json.dumps(record, indent=2) + "\n")


def read_diverged(run_dir: Path) -> dict[str, Any] | None:
    """What ``write_diverged`` recorded in ``run_dir``, or None (a healthy run)."""
    path = run_dir / DIVERGED_FILE
    if not path.exists():
        return None
    try:
        return dict(json.loads(path.read_text()))
    except (ValueError, TypeError):
        return {"reason": f"{DIVERGED_FILE} is unreadable"}
