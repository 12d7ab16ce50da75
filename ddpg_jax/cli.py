"""``ddpg-jax``: a thin command line over the library.

Each subcommand parses its arguments, calls one library function and prints. Invalid
input (a flag, a config value, an environment, a run directory, a checkpoint, a run
directory another ``train`` is writing) ends with one line on stderr that names what is
wrong, and exit status 2; an operating-system error (permission, read-only file system,
full disk, not a directory) with one line naming the operation and the path, and exit
status 1; no traceback. A training run stopped by SIGINT/SIGTERM writes a checkpoint and
exits 130/143; one that diverges (a non-finite loss, action or parameter), and an
evaluation of a checkpoint with non-finite parameters, exit 1. Output paths are checked
before the work starts, and printed JSON is strict (no NaN).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import sys
import traceback
from pathlib import Path
from typing import Annotated, Literal

import tyro

from ddpg_jax import __version__, compile_cache
from ddpg_jax.config import MAX_EVAL_EPISODES, UINT32_MAX, Config

COMMANDS = {
    "train": "train DDPG and write a run directory",
    "evaluate": "evaluate a run's checkpoint deterministically (optionally render a video)",
    "plot": "plot the learning curves of one or more runs",
    "parity": "compare the JAX agent with the PyTorch reference, number for number",
    "info": "print the versions of the packages, the devices JAX sees and the compilation cache",
}


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train DDPG and write a run directory (config.json, metrics.jsonl, episodes.csv,
    checkpoints/, eval.json, rewards.png, timing.json)."""

    cfg: Annotated[Config, tyro.conf.OmitArgPrefixes, tyro.conf.arg(name="")]
    config: Annotated[Path | None, tyro.conf.arg(metavar="FILE")] = None
    """TOML file of config fields (field = value), or a run's config.json; flags given on the command line override it."""
    run_dir: Annotated[
        Path | None, tyro.conf.arg(metavar="DIR", help_behavior_hint="(default: runs/ENV_ID-seedSEED)")
    ] = None
    """Where to write the run."""
    overwrite: bool = False
    """Replace an earlier run's files in --run-dir."""
    resume: Annotated[Path | None, tyro.conf.arg(metavar="DIR")] = None
    """Continue the run in this directory from its newest checkpoint, with its config; only --total-steps, --checkpoint-every and --keep-checkpoints may change."""
    progress: bool = True
    """Show a progress bar when stderr is a terminal."""
    track: Literal["tensorboard"] | None = None
    """Also write the records of metrics.jsonl as TensorBoard event files, to RUN_DIR/tensorboard (view: tensorboard --logdir runs)."""
    print_config: bool = False
    """Print the effective config (the file and every flag applied) as TOML, and exit without training."""
    compile_cache: Annotated[
        str | None,
        tyro.conf.arg(metavar="DIR|off", help_behavior_hint="(default: $DDPG_JAX_CACHE_DIR, else ~/.cache/ddpg_jax/jax-compilation-cache)"),
    ] = None
    """JAX's persistent compilation cache, so a second run of the same shapes skips compiling; off turns it off."""


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors as one ValueError line (no usage block)."""

    def error(self, message: str):
        raise ValueError(f"{message} (see {self.prog} --help)")


def _one_line(box: str) -> str:
    """The message of one of tyro's boxed errors, as one line."""
    lines = [ln.strip().strip("│╭╮╰╯").strip() for ln in box.splitlines()]
    body = []
    for ln in lines[1:]:
        if not ln or set(ln) <= set("─╰╯ "):
            break
        body.append(ln)
    return " ".join(body) or "invalid arguments (see --help)"


def _parse(cls, argv: list[str], default, prog: str):
    """``tyro.cli``, with its boxed usage errors turned into one ValueError line."""
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, default=default, args=argv, prog=prog)
    except SystemExit as e:
        if e.code in (0, None):
            sys.stderr.write(captured.getvalue())
            raise
        raise ValueError(_one_line(captured.getvalue())) from None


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
        from ddpg_jax.resume import resume_config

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
    from ddpg_jax.rundir import default_run_dir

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
        if rest or known.seeds or known.config or any(getattr(known, n) for n in HYPER_FIELDS):
            raise ValueError("--on-device --resume continues a batch with its own configs; "
                             "allowed: --total-steps and --no-progress only")
        from ddpg_jax.ondevice.driver import resume_batch

        configs, names = resume_batch(known.resume, known.total_steps)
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
    from ddpg_jax.rundir import CHECKPOINT_DIR

    found = list_checkpoints(Path(run_dir) / CHECKPOINT_DIR)
    if not found:
        return "interrupted at once (a second signal); no checkpoint was written"
    return (f"interrupted at once (a second signal); the newest checkpoint is {found[-1][1].name} "
            f"(step {found[-1][0]}); continue with: ddpg-jax train --resume {run_dir}")


def _evaluate(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax evaluate", description=COMMANDS["evaluate"])
    parser.add_argument("run_dir", type=Path, help="a run directory written by `ddpg-jax train`")
    parser.add_argument("--episodes", type=int, default=None, help="episodes (default: the run's eval_episodes)")
    parser.add_argument("--eval-seed", type=int, default=None, help="episode i starts from reset(seed=S+i) (default: the run's eval_seed)")
    parser.add_argument("--video", type=Path, default=None, help="also render one episode to this .gif or .mp4")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    parser.add_argument("--checkpoint", type=Path, default=None, help="evaluate this checkpoint of the run (default: its newest)")
    parser.add_argument("--compile-cache", default=None, metavar="DIR|off", help="JAX's persistent compilation cache (default: $DDPG_JAX_CACHE_DIR, else ~/.cache/ddpg_jax/jax-compilation-cache)")
    args = parser.parse_args(argv)
    _check_range("episodes", args.episodes, 1, MAX_EVAL_EPISODES)
    _check_range("eval_seed", args.eval_seed, 0, UINT32_MAX)
    if args.video:
        _check_video(args.video)

    import jax

    from ddpg_jax.checkpoint import checkpoint_path
    from ddpg_jax.console import Progress
    from ddpg_jax.envs import make_env
    from ddpg_jax.evaluation import evaluate, render_video
    from ddpg_jax.resources import check_eval_resources
    from ddpg_jax.resume import load_run
    from ddpg_jax.rundir import CHECKPOINT_DIR

    compile_cache.enable(args.compile_cache)
    config, ts, state = load_run(args.run_dir, args.checkpoint)
    step = int(state.env_steps)
    checkpoint = args.checkpoint or checkpoint_path(args.run_dir / CHECKPOINT_DIR, step)
    act = jax.jit(ts.agent.act)

    def policy(obs):
        return act(state.agent.actor_params, obs)

    episodes = args.episodes or config.eval_episodes
    seed = config.eval_seed if args.eval_seed is None else args.eval_seed
    env, spec = make_env(config.env_id)
    env.close()
    check_eval_resources(episodes, spec)
    limit = env.spec.max_episode_steps if env.spec else None
    bar = Progress(episodes * limit if limit else None, sys.stderr.isatty(), label="evaluate",
                   fields=())
    try:
        metrics = evaluate(policy, config.env_id, episodes, seed, progress=bar.update)
    finally:
        bar.stop()
    result = {"checkpoint": str(checkpoint), "step": step, **metrics}
    if args.video:
        result["video"] = str(render_video(policy, config.env_id, args.video, seed=seed))
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=False))
    else:
        print(f"{config.env_id}: checkpoint {checkpoint} (step {step}), {episodes} episodes "
              f"from seed {seed}")
        for key, value in result.items():
            if isinstance(value, float):
                print(f"  {key:<24} {value:10.3f}")
        if args.video:
            print(f"  {'video':<24} {result['video']}")
    return 0


def _check_range(name: str, value: int | None, low: int, high: int) -> None:
    if value is not None and not low <= value <= high:
        raise ValueError(f"{name}={value!r} is invalid; allowed: an integer in [{low}, {high}]")


def _check_video(path: Path) -> None:
    """The video's suffix and that its file can be written, before the evaluation runs."""
    from ddpg_jax.atomic import check_writable

    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"video={str(path)!r} has suffix {path.suffix!r}; allowed: '.gif' or '.mp4'")
    check_writable(path)


def _plot(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax plot", description=COMMANDS["plot"])
    parser.add_argument("run_dirs", type=Path, nargs="+", help="run directories")
    parser.add_argument("--out", type=Path, default=None, help="the PNG to write (default: RUN_DIR/rewards.png for one run, "
                        "plot.png beside the first run for several, e.g. runs/plot.png)")
    parser.add_argument("--window", type=int, default=10, help="moving-average window in episodes (default: 10)")
    args = parser.parse_args(argv)
    if args.window < 1:
        raise ValueError(f"window={args.window!r} is invalid; allowed: an integer >= 1")
    from ddpg_jax.atomic import check_writable
    from ddpg_jax.plotting import default_plot_path, plot_path, plot_runs

    out = args.out or default_plot_path(args.run_dirs)
    check_writable(plot_path(out))  # before reading the runs
    print(f"wrote {plot_runs(args.run_dirs, out, window=args.window)}")
    return 0


def _parity(argv: list[str]) -> int:
    parser = _Parser(
        prog="ddpg-jax parity", description=COMMANDS["parity"] + " (needs torch). Exit status 1 "
        "when a tolerance is broken.")
    parser.add_argument("--steps", type=int, default=100, help="updates to run; the table shows the differences after 0, 1 and N (default 100)")
    parser.add_argument("--dtype", choices=["float32", "float64"], default="float32", help="precision of both implementations")
    parser.add_argument("--run", type=int, default=0, metavar="ENV_STEPS", help="also compare a training run of this many environment steps, episode by episode (default 0: no run)")
    parser.add_argument("--config", type=Path, default=None, help="TOML file of config fields (default: the default config)")
    parser.add_argument("--buffer", choices=["uniform", "prioritized"], default=None, help="replay buffer of both implementations (default: the config's)")
    parser.add_argument("--n-step", type=int, default=None, help="n of the n-step returns (default: the config's)")
    parser.add_argument("--json", action="store_true", help="print the differences as JSON")
    args = parser.parse_args(argv)
    if args.steps < 1:
        raise ValueError(f"steps={args.steps!r} is invalid; allowed: an integer >= 1")
    if args.run < 0:
        raise ValueError(f"run={args.run!r} is invalid; allowed: an integer >= 0")
    from ddpg_jax.parity import format_report, run_parity

    config = Config.from_file(args.config) if args.config else Config()
    overrides = {"buffer": args.buffer, "n_step": args.n_step}
    config = config.replace(**{k: v for k, v in overrides.items() if v is not None})
    report = run_parity(config, steps=args.steps, dtype=args.dtype, run_steps=args.run)
    print(json.dumps(report.to_dict(), indent=2, allow_nan=False) if args.json
          else format_report(report))
    return 0 if report.ok else 1


def _info(argv: list[str]) -> int:
    argparse.ArgumentParser(prog="ddpg-jax info", description=COMMANDS["info"]).parse_args(argv)
    from ddpg_jax.info import collect

    found = collect()
    for name, version in found["versions"].items():
        print(f"{name:<13} {version or 'not installed'}")
    print(f"{'backend':<13} {found['backend']}")
    print(f"{'devices':<13} {', '.join(found['devices'])}")
    cache = found["compilation_cache"]
    print(f"{'compile cache':<13} {cache or f'off ({compile_cache.ENV_VAR}=off)'}")
    return 0


def _usage() -> str:
    lines = ["usage: ddpg-jax COMMAND [ARGS]  (ddpg-jax COMMAND --help for each)",
             "       ddpg-jax --version", "", "commands:"]
    lines += [f"  {name:<10} {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


# The innermost library call an OSError came from -> the operation, for its one line.
_OPERATIONS = {"mkdir": "create the directory", "open": "open", "read_text": "read",
               "read_bytes": "read", "write_text": "write", "write_bytes": "write",
               "unlink": "remove", "rmtree": "remove", "replace": "rename", "rename": "rename",
               "iterdir": "list", "stat": "read", "lock_run_dir": "lock", "write": "write",
               "flush": "write", "sync": "write", "truncate": "truncate"}


def _os_error(e: OSError) -> str:
    """One line for an OSError: the operation, the path and the system's reason."""
    notes = [n for n in getattr(e, "__notes__", ()) if n.startswith("operation: ")]
    if notes:  # set by ddpg_jax.atomic
        operation = notes[-1].removeprefix("operation: ")
    else:
        names = [f.name for f in traceback.extract_tb(e.__traceback__)]
        operation = next((_OPERATIONS[n] for n in reversed(names) if n in _OPERATIONS), "use")
    where = f" {e.filename!r}" if e.filename is not None else ""
    if getattr(e, "filename2", None) is not None:
        where += f" to {e.filename2!r}"
    return f"cannot {operation}{where}: {e.strerror or e}"


def _first_line(e: Exception) -> str:
    return str(e).splitlines()[0] if str(e) else type(e).__name__


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"ddpg-jax {__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    handlers = {"train": _train, "evaluate": _evaluate, "plot": _plot, "parity": _parity,
                "info": _info}
    if command not in handlers:
        print(f"ddpg-jax: unknown command {command!r}; allowed: {', '.join(handlers)}", file=sys.stderr)
        return 2
    try:
        return handlers[command](rest)
    except ValueError as e:  # config, environment, run-dir and checkpoint errors
        print(f"ddpg-jax {command}: error: {_first_line(e)}", file=sys.stderr)
        return getattr(e, "exit_code", 2)
    except OSError as e:  # permission, read-only file system, full disk, not a directory
        print(f"ddpg-jax {command}: error: {_os_error(e)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"ddpg-jax {command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
