"""``ddpg-jax train``: the host loop, or ``--on-device`` many runs in one compiled call."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ddpg_jax import compile_cache, host_devices
from ddpg_jax.cli.args import COMMANDS, _Parser, add_config_flags, config_changes, flag
from ddpg_jax.cli.values import batch_summary
from ddpg_jax.config import Config

# What --resume may change, on either loop: the rest of each run's config is its
# checkpoint's (``run.RESUME_MUTABLE``, kept here as text so that --help imports no jax).
DEVICE_RESUME_FIELDS = ("total_steps", "checkpoint_every", "keep_checkpoints")
DEVICE_RESUME_OPTIONS = ("--no-progress", "--compile-cache")


def train_parser() -> argparse.ArgumentParser:
    """Every option of ``train``, the host loop's and the device loop's."""
    parser = _Parser(prog="ddpg-jax train", description=(
        COMMANDS["train"] + " (config.json, metrics.jsonl, episodes.csv, checkpoints/, eval.json, "
        "rewards.png, timing.json). With --on-device, one directory per run under --run-dir."))
    parser.add_argument("--config", type=Path, default=None, metavar="FILE", help=(
        "TOML file of config fields (field = value), or a run's config.json; flags given on "
        "the command line override it (default: the defaults below)"))
    parser.add_argument("--run-dir", type=Path, default=None, metavar="DIR", help=(
        "where to write the run (default: runs/ENV_ID-seedSEED; with --on-device, "
        "runs/ondevice-ENV_ID, holding a directory per run)"))
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier run's files in --run-dir (default: off)")
    parser.add_argument("--resume", type=Path, default=None, metavar="DIR", help=(
        "continue the run in DIR from its newest checkpoint, with its config; only "
        "--total-steps, --checkpoint-every and --keep-checkpoints may change. With --on-device: "
        f"continue the batch in DIR; only {', '.join(map(flag, DEVICE_RESUME_FIELDS))}, "
        f"{', '.join(DEVICE_RESUME_OPTIONS)} may be given"))
    parser.add_argument("--on-device", action="store_true", help=(
        "train every combination of --seeds and the float fields' value lists (e.g. "
        "--actor-lr 1e-4,3e-4) in one compiled call of the on-device loop (the environments with a JAX version, listed by ddpg-jax info) (default: off: the host loop)"))
    parser.add_argument("--seeds", default=None, metavar="LIST", help=(
        "the runs' seeds, e.g. 0-7, 0,3,5 or 0-3,8, each once; with value lists, every "
        "combination with every seed. Without --on-device, all runs train in one process on "
        "a Gymnasium vector environment (the host vector loop), one directory each under "
        "--run-dir (default: runs/vector-ENV_ID) (default: --seed)"))
    parser.add_argument("--vector", choices=["sync", "async"], default=None, help=(
        "host vector loop (--seeds, value lists): step the runs' environments in this process "
        "(sync) or one process each (async: for environments whose step is expensive, Box2D, "
        "MuJoCo) (default: sync)"))
    parser.add_argument("--progress", action=argparse.BooleanOptionalAction, default=True,
                        help="show a progress bar when stderr is a terminal (default: True)")
    parser.add_argument("--track", choices=["tensorboard", "wandb"], default=None, help=(
        "host loop: also write the records of metrics.jsonl as TensorBoard event files, to "
        "RUN_DIR/tensorboard (view: tensorboard --logdir runs), or log them to Weights & "
        "Biases, offline to RUN_DIR/wandb unless W&B is configured (WANDB_MODE, or an API "
        "key) (default: None)"))
    parser.add_argument("--print-config", action="store_true", help=(
        "print the effective config (the file and every flag applied) as TOML, and exit "
        "without training (default: off)"))
    parser.add_argument("--compile-cache", default=None, metavar="DIR|off", help=(
        "JAX's persistent compilation cache, so a second run of the same shapes skips "
        "compiling; off turns it off (default: $DDPG_JAX_CACHE_DIR, else "
        "~/.cache/ddpg_jax/jax-compilation-cache)"))
    add_config_flags(parser)
    return parser


def _train(argv: list[str]) -> int:
    args = train_parser().parse_args(argv)
    changes = config_changes(args)
    if args.resume and args.config:
        raise ValueError("--resume continues a run with its own config; allowed: no --config")
    if args.resume and args.run_dir is not None and args.run_dir.resolve() != args.resume.resolve():
        raise ValueError(f"run_dir={str(args.run_dir)!r} differs from resume={str(args.resume)!r}; "
                         "allowed: --resume DIR alone (it continues in place)")
    from ddpg_jax.cli.vector import check_vector_flag, train_vector_cli, wants_vector

    vector_loop = not args.on_device and wants_vector(args, changes)
    check_vector_flag(args, vector_loop)
    if args.on_device:
        return _train_on_device(args, changes)
    if vector_loop:
        return train_vector_cli(args, changes)
    for name, value in changes.items():
        if isinstance(value, list):
            if len(value) > 1:
                raise ValueError(f"{name}={','.join(map(repr, value))} is a list; allowed: one "
                                 "number (value lists need --on-device)")
            changes[name] = value[0]
    if args.resume:
        from ddpg_jax.run import resume_config

        base = resume_config(args.resume)
    else:
        base = Config.from_file(args.config) if args.config else Config()
    config = base.replace(**changes)
    if args.print_config:
        print(config.to_toml(), end="")
        return 0
    compile_cache.enable(args.compile_cache)
    return _run_host(config, args.resume or args.run_dir, args)


def _run_host(config: Config, run_dir: Path | None, args: argparse.Namespace) -> int:
    from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted
    from ddpg_jax.loop import train  # after parsing: jax is slow to import
    from ddpg_jax.run.rundir import default_run_dir

    try:
        result = train(config, run_dir, overwrite=args.overwrite, resume=args.resume is not None,
                       progress=None if args.progress else False, track=args.track)
    except TrainingInterrupted as e:
        print(f"ddpg-jax train: interrupted: {e}; continue with: ddpg-jax train --resume "
              f"{e.run_dir}", file=sys.stderr)
        return e.exit_code
    except (KeyboardInterrupt, SystemExit) as e:  # a second signal: stopped at once
        print(f"ddpg-jax train: {_stopped_at_once(run_dir or default_run_dir(config))}",
              file=sys.stderr)
        return 130 if isinstance(e, KeyboardInterrupt) else e.code
    except TrainingDiverged as e:
        print(f"ddpg-jax train: error: {e}", file=sys.stderr)
        return 1
    rate = result["steps_per_second"]
    print(f"final eval: {result['mean_return']:.1f} ± {result['std_return']:.1f} over "
          f"{config.eval_episodes} episodes; "
          f"{'n/a' if rate is None else format(rate, '.0f')} env steps/s; wrote {result['run_dir']}")
    return 0


def _device_runs(args: argparse.Namespace, changes: dict[str, Any]) -> tuple[list[Config], list[str], Path]:
    """``--on-device``: the batch's configs, run names and root directory."""
    if args.resume:
        given = [flag(n) for n in changes if n not in DEVICE_RESUME_FIELDS]
        given += [f for f, on in (("--seeds", args.seeds is not None), ("--overwrite", args.overwrite)) if on]
        if given:
            raise ValueError(
                f"--on-device --resume continues a batch with its own configs; {', '.join(given)} "
                f"cannot change; allowed with it: {', '.join(map(flag, DEVICE_RESUME_FIELDS))}, "
                f"{', '.join(DEVICE_RESUME_OPTIONS)}")
        from ddpg_jax.ondevice.driver import resume_batch

        configs, names = resume_batch(args.resume, **{n: changes.get(n) for n in DEVICE_RESUME_FIELDS})
        return configs, names, args.resume
    from ddpg_jax.cli.vector import new_batch

    configs, names, pixels = new_batch(args, changes)
    base = configs[0]
    return configs, names, args.run_dir or Path("runs") / f"ondevice-{base.env_id}{pixels}"


def _train_on_device(args: argparse.Namespace, changes: dict[str, Any]) -> int:
    """``train --on-device``: all combinations of ``--seeds`` and the comma-separated values
    of the float hyperparameters in one compiled call, one run directory each."""
    for option, on in (("--track", args.track), ("--print-config", args.print_config)):
        if on:
            raise ValueError(f"{option} is the host loop's; allowed: {option} without --on-device")
    host_devices.configure()  # before jax is imported: a chunk's runs shard over the cores
    configs, names, root = _device_runs(args, changes)
    if configs[0].demos:  # the device loop does not load demonstrations
        raise ValueError(f"demos={configs[0].demos!r} is the host loop's; allowed: --demos without --on-device")
    compile_cache.enable(args.compile_cache)
    from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted
    from ddpg_jax.ondevice.driver import train_runs

    try:
        results = train_runs(configs, root, names, overwrite=args.overwrite,
                             resume=args.resume is not None,
                             progress=None if args.progress else False)
    except TrainingInterrupted as e:
        print(f"ddpg-jax train: interrupted: {e}; continue with: ddpg-jax train --on-device "
              f"--resume {root}", file=sys.stderr)
        return e.exit_code
    except TrainingDiverged as e:
        print(f"ddpg-jax train: error: {e}", file=sys.stderr)
        return 1
    print(batch_summary(results, configs[0].eval_episodes, "on the device (evaluated in Gymnasium)", root))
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
