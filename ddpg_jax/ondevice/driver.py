"""The host side of on-device runs: one compiled call per segment for all runs, a progress
bar, Ctrl-C at a segment boundary, and each run's lifecycle through the ``run`` package.

``train_runs(configs, root, names)`` trains the runs of one batch (``hyperparams.check_same_structure``)
together and writes ``root/NAME/`` for each, as the host loop writes a run directory:
``config.json``, ``metrics.jsonl`` and ``episodes.csv`` (episode, train and eval records;
the evaluations are the device's, on the same fixed starts), ``checkpoints/step-N.npz``
(``run.payload``'s one format, with the environment's state as arrays; ``run.load_run``
reads them, so ``ddpg-jax evaluate`` runs them in Gymnasium), ``eval.json`` (the final
policy evaluated in real Gymnasium on the host), ``rewards.png`` and ``timing.json``;
and ``root/ondevice.json``, the batch's run names in order.

``resume=True`` continues every run from its newest checkpoint under the one resume rule
(``run.rule``), bit for bit; a batch that stopped after its last checkpoint, in its final
evaluation or outputs, resumes to finish them.

A run whose loss, action or parameters go non-finite is marked (``run.write_diverged``:
``diverged.json`` says where and why, its last good checkpoint is kept) and its records
stop there, while the batch's other runs go on to the end; then ``TrainingDiverged``
names it. ``--resume`` leaves a marked run out.
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path
from typing import Any

from ddpg_jax.config import Config
from ddpg_jax.console import Progress
from ddpg_jax.envs import JaxEnv
from ddpg_jax.hyperparams import check_same_structure
from ddpg_jax.ondevice.batch import check_memory
from ddpg_jax.ondevice.batch_loop import MANIFEST, BatchLoop
from ddpg_jax.ondevice.scan import make_runner
from ddpg_jax.resources import available_memory
from ddpg_jax.run.files import read_config
from ddpg_jax.run.health import read_diverged
from ddpg_jax.run.rule import resume_config, with_changes
from ddpg_jax.run.rundir import lock_run_dir


def resume_batch(root: str | Path, total_steps: int | None = None,
                 **changes: Any) -> tuple[list[Config], list[str]]:
    """The configs (from each run's newest checkpoint) and names of the batch in ``root``,
    with ``total_steps`` and any other field the resume rule lets change
    (``run.RESUME_MUTABLE``: ``checkpoint_every``, ``keep_checkpoints``) replaced where
    given (not None)."""
    root = Path(root)
    try:
        names = json.loads((root / MANIFEST).read_text())["runs"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"run_dir={str(root)!r} holds no readable {MANIFEST}; allowed: a "
                         "directory written by `ddpg-jax train --on-device`") from None
    changes = {"total_steps": total_steps, **changes}
    # A run that diverged may have no checkpoint; train_runs leaves it out.
    return [with_changes(read_config(root / name), changes) if read_diverged(root / name)
            else resume_config(root / name, changes) for name in names], names


def train_runs(configs: list[Config], root: str | Path, names: list[str], *, overwrite: bool = False,
               resume: bool = False, progress: bool | None = None, quiet: bool = False,
               on_segment=None, manifest: bool = True, env: JaxEnv | None = None) -> list[dict[str, Any]]:
    """Trains ``configs`` as one batch on the device and writes ``root/NAME`` per run.

    Args:
      configs: the runs (``batch.combinations``); they differ only in seed and floats.
      root: the batch's directory.
      names: each run's directory name under ``root``.
      overwrite: replace earlier runs' files.
      resume: continue from the runs' newest checkpoints (``resume_batch``).
      progress: show a progress bar (default: when stderr is a terminal).
      quiet: print nothing.
      on_segment: called with the env step after each segment (tests use it).
      manifest: write ``root/ondevice.json`` (a sweep, whose batches share a root and are
        never resumed as batches, leaves it out).
      env: the JAX environment (default: ``env_id``'s, ``envs.make_jax_env``).

    Returns:
      Per run: ``eval.json``'s contents plus ``run_dir``.

    Raises:
      ValueError: a bad config, batch, run directory or checkpoint.
      TrainingInterrupted: SIGINT/SIGTERM; checkpoints of the last segment were written.
      TrainingDiverged: a run's loss, Q, action or parameters became non-finite (raised
        once the batch's other runs have finished).
    """
    skipped = []
    if resume:
        configs, names, skipped = _without_diverged(configs, names, Path(root))
    base = check_same_structure(configs)
    runner = make_runner(base, env)  # checks env_id
    spec = runner.env.spec
    check_memory(base, len(configs), spec.obs_dim, spec.act_dim, available_memory())
    root = Path(root)
    batch = BatchLoop(configs, runner, root, list(names), quiet)
    if skipped and not quiet:
        print(f"leaving out the runs that diverged: {', '.join(skipped)}", file=sys.stderr)
    with contextlib.ExitStack() as locks:  # each run directory's lock, held to the last file
        for run_dir in batch.run_dirs:
            locks.enter_context(lock_run_dir(run_dir, create=not resume))
        batch.start(resume, overwrite, manifest)
        if progress is None:
            progress = sys.stderr.isatty() and not quiet
        return batch.train(Progress(base.total_steps, progress, batch.step), resume, on_segment)


def _without_diverged(configs: list[Config], names: list[str],
                      root: Path) -> tuple[list[Config], list[str], list[str]]:
    """The runs to resume (those without ``diverged.json``) and the names of the others."""
    keep = [read_diverged(root / name) is None for name in names]
    if not any(keep):
        raise ValueError(f"run_dir={str(root)!r}: every run of the batch diverged (each says "
                         "where in its diverged.json); allowed: a batch with a run to resume")
    return ([c for c, k in zip(configs, keep, strict=True) if k],
            [n for n, k in zip(names, keep, strict=True) if k],
            [n for n, k in zip(names, keep, strict=True) if not k])

