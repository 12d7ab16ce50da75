"""``ddpg-jax train``: the host loop, or ``--on-device`` many runs in one compiled call."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ddpg_jax import compile_cache
from ddpg_jax.cli.args import TrainArgs, _parse
from ddpg_jax.config import Config


def _train(argv: list[str]) -> int:
    if "--on-device" in argv:
        return _train_on_device([a for a in argv if a != "--on-device"])
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", type=Path, default=None)
    pre.add_argument("--resume", type=Path, default=None)
    known, _ = pre.parse_known_args(argv)
    if known.resume and known.config:
        raise ValueError("--resume continues a run with its own config; allowed: no --config")
    if known.resume:
        from ddpg_jax.run import resume_config

        base = resume_config(known.resume)
    else:
        base = Config.from_file(known.config) if known.config else Config()
    args = _parse(
        TrainArgs, argv, TrainArgs(cfg=base, config=known.config, resume=known.resume),
        "ddpg-jax train",
    )
    run_dir = args.run_dir
    if args.resume:
        if run_dir is not None and Path(run_dir).resolve() != Path(args.resume).resolve():
            raise ValueError(
                f"run_dir={str(run_dir)!r} differs from resume={str(args.resume)!r}; "
                "allowed: --resume DIR alone (it continues in place)"
            )
        run_dir = args.resume
    if args.print_config:
        print(args.cfg.to_toml(), end="")
        return 0
    compile_cache.enable(args.compile_cache)
    from ddpg_jax.loop import (  # after parsing: jax is slow to import
        TrainingDiverged,
        TrainingInterrupted,
        train,
    )
    from ddpg_jax.run.rundir import default_run_dir

    try:
        result = train(
            args.cfg, run_dir, overwrite=args.overwrite, resume=args.resume is not None,
            progress=None if args.progress else False, track=args.track,
        )
    except TrainingInterrupted as e:
        print(f"ddpg-jax train: interrupted: {e}; continue with: ddpg-jax train --resume "
              f"{e.run_dir}", file=sys.stderr)
        return e.exit_code
    except (KeyboardInterrupt, SystemExit) as e:  # a second signal: stopped at once
        print(f"ddpg-jax train: {_stopped_at_once(run_dir or default_run_dir(args.cfg))}",
              file=sys.stderr)
        return 130 if isinstance(e, KeyboardInterrupt) else e.code
    except TrainingDiverged as e:
        print(f"ddpg-jax train: error: {e}", file=sys.stderr)
        return 1
    rate = result["steps_per_second"]
    print(
        f"final eval: {result['mean_return']:.1f} ± {result['std_return']:.1f} over "
        f"{args.cfg.eval_episodes} episodes; "
        f"{'n/a' if rate is None else format(rate, '.0f')} env steps/s; wrote {result['run_dir']}"
    )
    return 0


def _train_on_device(argv: list[str]) -> int:
    """``train --on-device``: all combinations of ``--seeds`` and the comma-separated values
    of the float hyperparameters in one compiled call, one run directory each."""
    from ddpg_jax.ondevice.batch import HYPER_FIELDS, combinations, parse_seeds, parse_values

    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--seeds", default=None)
    pre.add_argument("--config", type=Path, default=None)
    pre.add_argument("--resume", type=Path, default=None)
    pre.add_argument("--total-steps", type=int, default=None)
    for name in HYPER_FIELDS:
        pre.add_argument("--" + name.replace("_", "-"), dest=name, default=None)
    known, rest = pre.parse_known_args(argv)
    if "-h" in rest or "--help" in rest:
        print("on-device flags: --seeds 0-7 (ranges and lists: 0-3,8); a comma-separated list "
              f"for any of --{', --'.join(n.replace('_', '-') for n in HYPER_FIELDS)} (every "
              "combination, each with every seed, in one call); --resume ROOT [--total-steps N] "
              "continues a batch; --run-dir ROOT (default runs/ondevice-ENV_ID). Only "
              "Pendulum-v1. Config flags:\n")
    if known.resume:
        mutable = argparse.ArgumentParser(add_help=False)  # run.RESUME_MUTABLE, and progress
        mutable.add_argument("--checkpoint-every", type=int, default=None)
        mutable.add_argument("--keep-checkpoints", type=int, default=None)
        mutable.add_argument("--no-progress", action="store_true")
        changes, rest = mutable.parse_known_args(rest)
        if rest or known.seeds or known.config or any(getattr(known, n) for n in HYPER_FIELDS):
            raise ValueError("--on-device --resume continues a batch with its own configs; "
                             "allowed: --total-steps, --checkpoint-every, --keep-checkpoints "
                             "and --no-progress only")
        from ddpg_jax.ondevice.driver import resume_batch

        configs, names = resume_batch(known.resume, known.total_steps,
                                      checkpoint_every=changes.checkpoint_every,
                                      keep_checkpoints=changes.keep_checkpoints)
        root, progress, overwrite = known.resume, True, False
    else:
        values = {n: parse_values(n, getattr(known, n)) for n in HYPER_FIELDS if getattr(known, n)}
        firsts = [x for n, v in values.items() for x in ("--" + n.replace("_", "-"), repr(v[0]))]
        steps = ["--total-steps", str(known.total_steps)] if known.total_steps is not None else []
        default = Config.from_file(known.config) if known.config else Config()
        args = _parse(TrainArgs, rest + firsts + steps, TrainArgs(cfg=default),
                      "ddpg-jax train --on-device")
        base = args.cfg
        seeds = parse_seeds(known.seeds) if known.seeds else [base.seed]
        configs, names = combinations(base, seeds, values)
        root = args.run_dir or Path("runs") / f"ondevice-{base.env_id}"
        progress, overwrite = args.progress, args.overwrite
        compile_cache.enable(args.compile_cache)
    progress = progress and "--no-progress" not in argv
    from ddpg_jax.console import TrainingDiverged, TrainingInterrupted
    from ddpg_jax.ondevice.driver import train_runs

    try:
        results = train_runs(configs, root, names, overwrite=overwrite, resume=known.resume is not None,
                             progress=None if progress else False)
    except TrainingInterrupted as e:
        print(f"ddpg-jax train: interrupted: {e}; continue with: ddpg-jax train --on-device "
              f"--resume {root}", file=sys.stderr)
        return e.exit_code
    except TrainingDiverged as e:
        print(f"ddpg-jax train: error: {e}", file=sys.stderr)
        return 1
    import statistics

    median = statistics.median(r["mean_return"] for r in results)
    rate = results[0]["steps_per_second"]
    print(f"{len(results)} runs on the device: median final eval {median:.1f} "
          f"(Gymnasium, {configs[0].eval_episodes} episodes each); "
          f"{'n/a' if rate is None else format(rate * len(results), '.0f')} env steps/s in all; "
          f"wrote {root}")
    return 0


def _stopped_at_once(run_dir: Path) -> str:
    """The line for a run stopped by a second signal: where it can be resumed from."""
    from ddpg_jax.checkpoint import list_checkpoints
    from ddpg_jax.run.rundir import CHECKPOINT_DIR

    found = list_checkpoints(Path(run_dir) / CHECKPOINT_DIR)
    if not found:
        return "interrupted at once (a second signal); no checkpoint was written"
    return (f"interrupted at once (a second signal); the newest checkpoint is {found[-1][1].name} "
            f"(step {found[-1][0]}); continue with: ddpg-jax train --resume {run_dir}")


