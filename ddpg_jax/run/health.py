"""A run's health: where a train state first went non-finite, and the one
``TrainingDiverged`` every loop raises for it.

The train step records, per ``HEALTH_FIELDS`` entry, the first env step at which that
value went non-finite (0: never). A loop reads it where it syncs with the device anyway;
the host loop also scans the parameters, which the record does not cover.
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from ddpg_jax.console import TrainingDiverged
from ddpg_jax.train_step import HEALTH_FIELDS, TrainState

ADVICE = "a smaller actor_lr / critic_lr usually helps"

__all__ = ["ADVICE", "TrainingDiverged", "check_health", "divergence", "non_finite_parts"]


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


def check_health(state: TrainState, step: int, kept: Path | None, run: str | None = None,
                 scan_parameters: bool = True) -> None:
    """Raises ``TrainingDiverged`` where ``divergence`` finds something.

    Args:
      state, step, scan_parameters: as ``divergence``.
      kept: the run's last good checkpoint (None: none was written).
      run: the run's name, for a message about one run of a batch.
    """
    found = divergence(state, step, scan_parameters)
    if found is None:
        return
    where, what = found
    prefix = f"run {run}: " if run else ""
    saved = f"the last good checkpoint is {kept}" if kept else "no checkpoint was written"
    raise TrainingDiverged(f"{prefix}step {where}: {what}; training stopped, {saved} ({ADVICE})")
