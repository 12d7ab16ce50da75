"""``ddpg-jax train --seeds LIST`` (or a float field's value list) without ``--on-device``:
the host vector loop, every run of any Gymnasium environment in one process."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ddpg_jax.cli.args import flag
from ddpg_jax.cli.values import batch_summary, parse_seeds
from ddpg_jax.config import Config

# What --resume of a batch may change (``run.RESUME_MUTABLE``), besides these options.
RESUME_FIELDS = ("total_steps", "checkpoint_every", "keep_checkpoints")
RESUME_OPTIONS = ("--vector", "--no-progress", "--compile-cache", "--track")


def wants_vector(args: argparse.Namespace, changes: dict[str, Any]) -> bool:
    """Whether ``train`` (without ``--on-device``) runs the host vector loop: ``--seeds``,
    a value list of several numbers, or ``--resume`` of a batch's directory."""
    if args.resume is not None:
        resume = Path(args.resume)
        if (resume.parent / "vector.json").is_file() and (resume / "batch.json").is_file():
            raise ValueError(f"run_dir={str(resume)!r} is one run of a host vector batch, which "
                             f"resumes together; allowed: ddpg-jax train --resume {str(resume.parent)!r}")
        return (resume / "vector.json").is_file()
    return args.seeds is not None or any(isinstance(v, list) and len(v) > 1 for v in changes.values())


def check_vector_flag(args: argparse.Namespace, vector_loop: bool) -> None:
    """``--vector`` picks the host vector loop's environment; refused where it does nothing."""
    if args.vector is None:
        return
    if args.on_device:
        raise ValueError(f"vector={args.vector!r} is the host vector loop's; allowed: --vector "
                         "with --seeds without --on-device (the device loop steps JAX environments)")
    if not vector_loop:
        raise ValueError(f"vector={args.vector!r} needs several runs; allowed: --vector with "
                         "--seeds LIST or a value list (e.g. --actor-lr 1e-4,3e-4)")


def _runs(args: argparse.Namespace, changes: dict[str, Any]) -> tuple[list[Config], list[str], Path, str]:
    """The batch's configs, run names, root directory and vector mode."""
    if args.resume:
        given = [flag(n) for n in changes if n not in RESUME_FIELDS]
        given += [f for f, on in (("--seeds", args.seeds is not None), ("--overwrite", args.overwrite)) if on]
        if given:
            raise ValueError(
                f"--resume continues a batch with its own configs; {', '.join(given)} cannot "
                f"change; allowed with it: {', '.join(map(flag, RESUME_FIELDS))}, {', '.join(RESUME_OPTIONS)}")
        from ddpg_jax.vector_loop import resume_vector

        configs, names, mode = resume_vector(args.resume, **{n: changes.get(n) for n in RESUME_FIELDS})
        return configs, names, Path(args.resume), args.vector or mode
    configs, names, pixels = new_batch(args, changes)
    base = configs[0]
    return configs, names, args.run_dir or Path("runs") / f"vector-{base.env_id}{pixels}", args.vector or "sync"


def train_vector_cli(args: argparse.Namespace, changes: dict[str, Any]) -> int:
    """``train --seeds``: one run directory per run under the batch's root."""
    if args.print_config:
        raise ValueError("--print-config shows one run's config; allowed: --print-config without "
                         "--seeds or value lists")
    from ddpg_jax import compile_cache, host_devices

    host_devices.configure()  # before jax is imported: the runs axis shards over the cores
    configs, names, root, mode = _runs(args, changes)

    compile_cache.enable(args.compile_cache)
    from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted
    from ddpg_jax.vector_loop import train_vector

    try:
        results = train_vector(configs, root, names, vector=mode, overwrite=args.overwrite,
                               resume=args.resume is not None, track=args.track,
                               progress=None if args.progress else False)
    except TrainingInterrupted as e:
        print(f"ddpg-jax train: interrupted: {e}; continue with: ddpg-jax train --resume {root}",
              file=sys.stderr)
        return e.exit_code
    except (KeyboardInterrupt, SystemExit) as e:  # a second signal: stopped at once
        print(f"ddpg-jax train: interrupted at once (a second signal); continue from the newest "
              f"checkpoints with: ddpg-jax train --resume {root}", file=sys.stderr)
        return 130 if isinstance(e, KeyboardInterrupt) else e.code
    except TrainingDiverged as e:
        print(f"ddpg-jax train: error: {e}", file=sys.stderr)
        return 1
    print(batch_summary(results, configs[0].eval_episodes, f"in one process ({mode} vector env)", root))
    return 0


def new_batch(args: argparse.Namespace, changes: dict[str, Any]) -> tuple[list[Config], list[str], str]:
    """A new batch's configs and run names (every combination of ``--seeds`` and the float
    fields' value lists over ``--config``), and ``"-pixels"`` or ``""`` for its root's name;
    shared by the host vector loop and the device loop."""
    from ddpg_jax.ondevice.batch import combinations

    values = {n: v for n, v in changes.items() if isinstance(v, list)}
    fixed = {n: v for n, v in changes.items() if not isinstance(v, list)}
    if args.seeds is not None and "seed" in fixed:
        raise ValueError("seed and seeds are both given; allowed: --seeds LIST, or --seed N for one run")
    base = Config.from_file(args.config) if args.config else Config()
    base = base.replace(**fixed, **{n: v[0] for n, v in values.items()})
    seeds = parse_seeds(args.seeds) if args.seeds is not None else [base.seed]
    configs, names = combinations(base, seeds, values)
    return configs, names, "-pixels" if base.pixels else ""
