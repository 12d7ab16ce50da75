"""The host vector loop: many seeded runs of any Gymnasium environment in one process.

``train_vector(configs, root, names)`` steps a Gymnasium vector environment of the runs'
environments (``envs.make_vector_env``: sync or async, SAME_STEP autoreset) and advances
every run's agent with one jitted call per env step, ``vmap`` of the host loop's fused
train step over the stacked train states (the float hyperparameters may differ between
runs, as on the device). Each sub-environment is seeded, reset and stepped as its run's
environment is alone (``loop.train``), the transition that ends an episode is stored with
the episode's last observation (never the reset's), and truncation bootstraps as the
config says; so each run is its single run, up to the rounding of the batched matmuls.

Each run writes ``root/NAME/`` through the ``run`` package as a single run does
(``config.json``, ``batch.json``, ``metrics.jsonl``, ``episodes.csv``,
``checkpoints/``, ``eval.json``, ``rewards.png``, ``timing.json``), and ``root/vector.json``
lists the runs for ``--resume ROOT``, which continues them bit for bit. A run whose
loss, action or parameters go non-finite is marked (``diverged.json``) and stops; the
others go on, and ``TrainingDiverged`` names it at the end.

Checkpoints come on schedule, mid-episode too: where an environment's state cannot be
read out (``envs.can_snapshot_mid_episode``: Box2D, MuJoCo), its checkpoint holds the
RNG state of the episode's reset and the actions since, and a resume replays them
(``RunEnv.snapshot``), checking that the replay lands on the saved observation. (The
single run waits for its own episode's end instead.)
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.atomic import write_atomic
from ddpg_jax.batch_chunks import chunks, resumed_groups
from ddpg_jax.checkpoint import CheckpointError
from ddpg_jax.config import Config
from ddpg_jax.console import Progress
from ddpg_jax.envs import make_env
from ddpg_jax.envs.vector_env import check_vector_mode, make_vector_env
from ddpg_jax.hyperparams import check_same_structure, stack_hyperparams
from ddpg_jax.loop import check_host_loop
from ddpg_jax.ondevice.batch import membership, stacked_hyperparams
from ddpg_jax.ondevice.scan import default_max_runs, runs_sharding, seed_keys
from ddpg_jax.resources import available_memory, memory_parts, over_budget
from ddpg_jax.run.files import read_config, write_batch, write_config
from ddpg_jax.run.health import read_diverged
from ddpg_jax.run.payload import GYMNASIUM, template
from ddpg_jax.run.resume import ResumePoint, commit_point, read_point
from ddpg_jax.run.rule import check_not_finished, resume_config, with_changes
from ddpg_jax.run.rundir import lock_run_dir, prepare_run_dir
from ddpg_jax.train_step import train_step_for
from ddpg_jax.vector_steps import VectorRuns

MANIFEST = "vector.json"


def check_vector_memory(config: Config, runs: int, obs_dim: int, act_dim: int,
                        available: int | None) -> None:
    """Refuses ``runs`` host runs of ``config`` that cannot fit in ``available`` bytes
    (``resources.memory_parts`` per run, a buffer each), naming the field or ``--seeds``."""
    found = over_budget(config, memory_parts(config, obs_dim, act_dim, runs), available)
    if not found:
        return
    field, shown, total = found
    raise ValueError(
        f"{field}={shown} is invalid for {runs} runs in one process: they would need about "
        f"{total / 2**30:.1f} GiB of memory (one replay buffer per run, obs_dim {obs_dim}), "
        f"{available / 2**30:.1f} GiB are available; allowed: a smaller {field}, or fewer runs "
        "(--seeds, value lists)")


def resume_vector(root: str | Path, total_steps: int | None = None,
                  **changes: Any) -> tuple[list[Config], list[str], str]:
    """The configs (each run's newest checkpoint's), names and vector mode of the runs in
    ``root``, with the fields ``run.RESUME_MUTABLE`` lets change replaced where given."""
    root = Path(root)
    try:
        manifest = json.loads((root / MANIFEST).read_text())
        names, mode = list(manifest["runs"]), str(manifest["vector"])
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"run_dir={str(root)!r} holds no readable {MANIFEST}; allowed: a "
                         "directory written by `ddpg-jax train --seeds`") from None
    changes = {"total_steps": total_steps, **changes}
    return [with_changes(read_config(root / n), changes) if read_diverged(root / n)
            else resume_config(root / n, changes) for n in names], names, mode


def is_vector_root(path: str | Path) -> bool:
    """Whether ``path`` holds the runs of a host vector batch (its ``vector.json``)."""
    return (Path(path) / MANIFEST).is_file()


def train_vector(configs: list[Config], root: str | Path, names: list[str], *,
                 vector: str = "sync", overwrite: bool = False, resume: bool = False,
                 progress: bool | None = None, quiet: bool = False, track: str | None = None,
                 manifest: bool = True, dtype: Any = jnp.float32,
                 max_runs: int | None = None) -> list[dict[str, Any]]:
    """Trains ``configs`` together on the host and writes ``root/NAME`` per run.

    Args:
      configs: the runs (``ondevice.batch.combinations``); they differ only in seed and
        the float hyperparameters.
      root: the batch's directory.
      names: each run's directory name under ``root``.
      vector: ``"sync"`` (one process) or ``"async"`` (a process per environment).
      overwrite: replace earlier runs' files.
      resume: continue from the runs' newest checkpoints (``resume_vector``).
      progress: show a progress bar (default: when stderr is a terminal).
      quiet: print nothing.
      track: also mirror each run's records to a tracker (as ``loop.train``).
      manifest: write ``root/vector.json`` (a sweep, whose batches share a root, leaves it out).
      dtype: the runs' float dtype (float64 needs ``jax_enable_x64``; tests).
      max_runs: the most runs of one vmapped call (``batch_chunks.chunks``; default
        ``batch_chunks.MAX_RUNS`` on a CPU). A resumed batch keeps the chunks
        ``vector.json`` recorded.

    Returns:
      Per run: ``eval.json``'s contents plus ``run_dir`` and ``steps_per_second``.

    Raises:
      ValueError: a bad config, batch, vector mode, run directory or checkpoint, or more
        runs than memory holds.
      TrainingInterrupted: SIGINT/SIGTERM; each run's checkpoint was written first.
      TrainingDiverged: a run's loss, action or parameters became non-finite (raised once
        the others have finished).
    """
    root, names, skipped = Path(root), list(names), []
    if resume:
        configs, names, skipped = _without_diverged(configs, names, root)
    base = check_same_structure(configs)
    check_host_loop(base)
    if base.demos:
        raise ValueError(f"demos={base.demos!r} is the single host loop's; allowed: --demos "
                         "without --seeds or value lists")
    check_vector_mode(vector, base.gym_id)
    probe, spec = make_env(base.gym_id)  # fails early on a bad id or action space
    probe.close()
    check_vector_memory(base, len(configs), spec.obs_dim, spec.act_dim, available_memory())
    ts = train_step_for(base, spec.obs_dim, spec.act_dim, dtype)
    run_dirs = [root / n for n in names]
    parts = _parts(names, root, resume, max_runs)
    with contextlib.ExitStack() as stack:  # the locks, held to the last file; the env
        for run_dir in run_dirs:
            stack.enter_context(lock_run_dir(run_dir, create=not resume))
        envs = make_vector_env(base.gym_id, [c.seed for c in configs], vector)
        stack.callback(envs.close)
        obs, _ = envs.reset(seed=[c.seed for c in configs])
        start = _load(configs, run_dirs, ts, spec, envs, root) if resume else None
        if start is None:
            for run_dir in run_dirs:
                prepare_run_dir(run_dir, overwrite)
        step = start[3] if start else 0
        for part in parts:
            runs, devices = membership(configs[part], names[part]), _devices(part)
            for run_dir, config, name in zip(run_dirs[part], configs[part], names[part], strict=True):
                write_config(run_dir, config)
                write_batch(run_dir, name, runs, step, devices=devices)
        if manifest:
            write_atomic(root / MANIFEST, json.dumps(
                {"runs": names, "vector": vector, "chunks": [names[p] for p in parts]}, indent=2) + "\n")
        if skipped and not quiet:
            print(f"leaving out the runs that diverged: {', '.join(skipped)}", file=sys.stderr)
        if progress is None:
            progress = sys.stderr.isatty() and not quiet
        runs = VectorRuns(configs, names, run_dirs, root, ts, spec, envs, quiet, track, parts,
                          [runs_sharding(p.stop - p.start) for p in parts])
        if start is None:
            runs.begin(_init_states(ts, configs, dtype), obs)
        else:
            runs.resume_from(*start)
        return runs.train(Progress(base.total_steps, progress, step))


def _parts(names: list[str], root: Path, resume: bool, max_runs: int | None) -> list[slice]:
    """The batch's chunks as consecutive slices of its runs: on ``resume``, those
    ``vector.json`` recorded (a batch written before chunking is one chunk); else
    ``batch_chunks.chunks`` over the host devices."""
    if not resume:
        size = default_max_runs(len(names)) if max_runs is None else max_runs
        return chunks(len(names), len(jax.devices()), size)
    recorded = None
    with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
        recorded = json.loads((root / MANIFEST).read_text())["chunks"]
    groups = resumed_groups(names, recorded)
    if any(g != list(range(g[0], g[-1] + 1)) for g in groups):  # not consecutive: one chunk
        return [slice(0, len(names))]
    return [slice(g[0], g[-1] + 1) for g in groups]


def _devices(part: slice) -> int:
    """The devices a chunk's runs axis is sharded over (``runs_sharding``)."""
    sharding = runs_sharding(part.stop - part.start)
    return 1 if sharding is None else len(sharding.mesh.devices)


def _init_states(ts, configs: list[Config], dtype):
    """The runs' first train states, stacked: ``ts.init`` of each seed's key, vmapped."""
    hyper = None if stacked_hyperparams(configs) is None else stack_hyperparams(configs, np.dtype(dtype))
    init = jax.vmap(ts.init, in_axes=(0, None if hyper is None else 0))
    return jax.jit(init)(seed_keys([c.seed for c in configs]), hyper)


def _load(configs: list[Config], run_dirs: list[Path], ts, spec, envs, root: Path):
    """Every run's checked newest checkpoint, each sub-environment put where it was, then
    (every check passed) the metrics files cut back: ``(states, actions, obs, step,
    counters, checkpoint paths)``."""
    tmpl = template(ts, spec.obs_dim, spec.act_dim)
    points: list[ResumePoint] = [read_point(d, c, tmpl, GYMNASIUM)
                                 for d, c in zip(run_dirs, configs, strict=True)]
    steps = sorted({p.counters.step for p in points})
    if len(steps) != 1:
        raise CheckpointError(f"the runs' newest checkpoints are at different steps {steps}; "
                              "delete the newer ones to resume together")
    check_not_finished(run_dirs, configs[0].total_steps, steps[0], root)
    envs.set_attr("pending", [(p.extra.get("env"), c.seed, p.tree["obs"])
                              for p, c in zip(points, configs, strict=True)])
    for point, why in zip(points, envs.call("restore_pending"), strict=True):
        if why is not None:
            raise CheckpointError(f"checkpoint {str(point.path)!r} cannot be resumed: {why}{point.hint}")
    for run_dir, point in zip(run_dirs, points, strict=True):
        commit_point(run_dir, point)
    trees = [p.tree for p in points]
    states = jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *[t["state"] for t in trees])
    actions = jnp.asarray(np.stack([t["action"] for t in trees]))
    obs = np.stack([t["obs"] for t in trees])
    return states, actions, obs, steps[0], [p.counters for p in points], [p.path for p in points]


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


__all__ = ["MANIFEST", "check_vector_memory", "is_vector_root", "resume_vector",
           "train_vector"]
