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

import jax

from ddpg_jax.atomic import write_atomic
from ddpg_jax.batch_chunks import chunks, resumed_groups
from ddpg_jax.checkpoint import CheckpointError
from ddpg_jax.config import Config
from ddpg_jax.console import Progress
from ddpg_jax.envs import JaxEnv
from ddpg_jax.hyperparams import check_same_structure
from ddpg_jax.ondevice.batch import check_memory, membership, stacked_hyperparams
from ddpg_jax.ondevice.batch_loop import BatchLoop, Shared
from ddpg_jax.ondevice.chunk_loop import train_chunks
from ddpg_jax.ondevice.scan import default_max_runs, make_runner
from ddpg_jax.resources import available_memory
from ddpg_jax.run.files import read_config
from ddpg_jax.run.health import read_diverged
from ddpg_jax.run.rule import check_not_finished, resume_config, with_changes
from ddpg_jax.run.rundir import lock_run_dir

MANIFEST = "ondevice.json"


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
               on_segment=None, manifest: bool = True, env: JaxEnv | None = None,
               max_runs: int | None = None) -> list[dict[str, Any]]:
    """Trains ``configs`` as one batch on the device and writes ``root/NAME`` per run.

    The batch advances in chunks (``batch_chunks.chunks``: at most ``max_runs`` runs
    each, sized to shard over the devices), one compiled call per chunk and segment, the
    chunks in turn (``chunk_loop``); each run's ``batch.json`` names its chunk, and
    ``ondevice.json`` the chunks, which ``resume`` keeps.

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
      max_runs: the most runs of a chunk (default: ``batch_chunks.MAX_RUNS`` on a CPU,
        the whole batch on another backend).

    Returns:
      Per run: ``eval.json``'s contents plus ``run_dir``.

    Raises:
      ValueError: a bad config, batch, run directory or checkpoint.
      TrainingInterrupted: SIGINT/SIGTERM; checkpoints of the last segment were written.
      TrainingDiverged: a run's loss, Q, action or parameters became non-finite (raised
        once the batch's other runs have finished).
    """
    root = Path(root)
    groups = _chunk_groups(len(configs), list(names), root, resume, max_runs)
    skipped: list[str] = []
    if resume:
        groups, skipped = _without_diverged(groups, list(names), root)
    keep = [i for g in groups for i in g]
    configs, names = [configs[i] for i in keep], [names[i] for i in keep]
    base = check_same_structure(configs)
    runner = make_runner(base, env)  # checks env_id
    spec = runner.env.spec
    check_memory(base, len(configs), spec.obs_dim, spec.act_dim, available_memory())
    hyperparams = None if resume else stacked_hyperparams(configs)
    shared = Shared(runner, len(configs), hyperparams is not None)
    runs, at = membership(configs, names), 0
    chunks = []
    for group in groups:
        part = slice(at, at + len(group))
        at += len(group)
        chunks.append(BatchLoop(configs[part], shared, root, names[part], quiet,
                                None if hyperparams is None else jax.tree.map(lambda x, p=part: x[p], hyperparams),
                                runs[part]))
    if skipped and not quiet:
        print(f"leaving out the runs that diverged: {', '.join(skipped)}", file=sys.stderr)
    with contextlib.ExitStack() as locks:  # each run directory's lock, held to the last file
        for chunk in chunks:
            for run_dir in chunk.run_dirs:
                locks.enter_context(lock_run_dir(run_dir, create=not resume))
        if resume:
            _check_resumable(chunks, base, root)
        for chunk in chunks:
            chunk.start(resume, overwrite)
        if manifest:
            write_atomic(root / MANIFEST, json.dumps(
                {"runs": list(names), "chunks": [c.names for c in chunks]}, indent=2) + "\n")
        if progress is None:
            progress = sys.stderr.isatty() and not quiet
        return train_chunks(chunks, Progress(base.total_steps, progress, chunks[0].step),
                            resume, quiet, on_segment, root)


def _chunk_groups(n_runs: int, names: list[str], root: Path, resume: bool,
                  max_runs: int | None) -> list[list[int]]:
    """The batch's chunks as lists of run indices: on ``resume``, those ``ondevice.json``
    recorded (a batch written before chunking was one chunk); else ``chunks`` over the
    devices."""
    if resume:
        recorded = None
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            recorded = json.loads((root / MANIFEST).read_text())["chunks"]
        return resumed_groups(names, recorded)
    size = default_max_runs(n_runs) if max_runs is None else max_runs
    return [list(range(n_runs))[s] for s in chunks(n_runs, len(jax.devices()), size)]


def _check_resumable(chunks: list[BatchLoop], base: Config, root: Path) -> None:
    """Before anything changes: every run's newest checkpoint reads, all at one step, and
    the batch has not finished already."""
    steps = sorted({c.read_points() for c in chunks})
    if len(steps) != 1:
        raise CheckpointError(f"the runs' newest checkpoints are at different steps {steps}; "
                              "delete the newer ones to resume together")
    check_not_finished([d for c in chunks for d in c.run_dirs], base.total_steps, steps[0], root)


def _without_diverged(groups: list[list[int]], names: list[str],
                      root: Path) -> tuple[list[list[int]], list[str]]:
    """The chunks less the runs with ``diverged.json`` (a chunk left empty goes), and the
    names of those runs."""
    diverged = {i for i, name in enumerate(names) if read_diverged(root / name) is not None}
    if len(diverged) == len(names):
        raise ValueError(f"run_dir={str(root)!r}: every run of the batch diverged (each says "
                         "where in its diverged.json); allowed: a batch with a run to resume")
    kept = [[i for i in g if i not in diverged] for g in groups]
    return [g for g in kept if g], [names[i] for i in sorted(diverged)]
