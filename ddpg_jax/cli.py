"""``ddpg-jax``: a thin command line over the library.

Each subcommand parses its arguments, calls one library function and prints. Invalid
input (a config value, an environment, a run directory, a checkpoint) ends with one
line on stderr that names what is wrong, and exit status 2; no traceback. A training
run stopped by SIGINT/SIGTERM writes a checkpoint and exits 130/143; one that diverges
(a non-finite loss, action or parameter) exits 1.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import io
import json
import sys
from pathlib import Path
from typing import Annotated

import tyro

from ddpg_jax.config import Config

COMMANDS = {
    "train": "train DDPG and write a run directory",
    "evaluate": "evaluate a run's checkpoint deterministically (optionally render a video)",
    "plot": "plot the learning curves of one or more runs",
    "parity": "compare the JAX agent with the PyTorch reference, number for number",
}


@dataclasses.dataclass(frozen=True)
class TrainArgs:
    """Train DDPG and write a run directory (config.json, metrics.jsonl, episodes.csv,
    checkpoints/, eval.json, rewards.png, timing.json)."""

    cfg: Annotated[Config, tyro.conf.OmitArgPrefixes, tyro.conf.arg(name="")]
    config: Path | None = None
    """TOML file of config fields (field = value); flags given on the command line override it."""
    run_dir: Path | None = None
    """Where to write the run (default: runs/ENV_ID-seedSEED)."""
    overwrite: bool = False
    """Replace an earlier run's files in --run-dir."""
    resume: Path | None = None
    """Continue the run in this directory from its newest checkpoint, with its config; only --total-steps, --checkpoint-every and --keep-checkpoints may change."""
    progress: bool = True
    """Show a progress bar when stderr is a terminal."""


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
        from ddpg_jax.loop import resume_config

        base = resume_config(known.resume)
    else:
        base = Config.from_toml(known.config) if known.config else Config()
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
    from ddpg_jax.loop import (  # after parsing: jax is slow to import
        TrainingDiverged,
        TrainingInterrupted,
        train,
    )

    try:
        result = train(
            args.cfg, run_dir, overwrite=args.overwrite, resume=args.resume is not None,
            progress=None if args.progress else False,
        )
    except TrainingInterrupted as e:
        print(f"ddpg-jax train: interrupted: {e}; continue with: ddpg-jax train --resume "
              f"{e.run_dir}", file=sys.stderr)
        return e.exit_code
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
        default = Config.from_toml(known.config) if known.config else Config()
        args = _parse(TrainArgs, rest + firsts + steps, TrainArgs(cfg=default),
                      "ddpg-jax train --on-device")
        base = args.cfg
        seeds = parse_seeds(known.seeds) if known.seeds else [base.seed]
        configs, names = combinations(base, seeds, values)
        root = args.run_dir or Path("runs") / f"ondevice-{base.env_id}"
        progress, overwrite = args.progress, args.overwrite
    progress = progress and "--no-progress" not in argv
    from ddpg_jax.loop import TrainingDiverged, TrainingInterrupted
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


def _evaluate(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="ddpg-jax evaluate", description=COMMANDS["evaluate"])
    parser.add_argument("run_dir", type=Path, help="a run directory written by `ddpg-jax train`")
    parser.add_argument("--episodes", type=int, default=None, help="episodes (default: the run's eval_episodes)")
    parser.add_argument("--eval-seed", type=int, default=None, help="episode i starts from reset(seed=S+i) (default: the run's eval_seed)")
    parser.add_argument("--video", type=Path, default=None, help="also render one episode to this .gif or .mp4")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    parser.add_argument("--checkpoint", type=Path, default=None, help="evaluate this checkpoint of the run (default: its newest)")
    args = parser.parse_args(argv)
    if args.episodes is not None and args.episodes < 1:
        raise ValueError(f"episodes={args.episodes!r} is invalid; allowed: an integer >= 1")

    import jax

    from ddpg_jax.evaluate import evaluate, render_video
    from ddpg_jax.loop import load_run

    config, ts, state = load_run(args.run_dir, args.checkpoint)
    act = jax.jit(ts.agent.act)

    def policy(obs):
        return act(state.agent.actor_params, obs)

    episodes = args.episodes or config.eval_episodes
    seed = config.eval_seed if args.eval_seed is None else args.eval_seed
    result = evaluate(policy, config.env_id, episodes, seed)
    if args.video:
        result["video"] = str(render_video(policy, config.env_id, args.video, seed=seed))
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{config.env_id}, {episodes} episodes from seed {seed}")
        for key in ("mean_return", "std_return", "upright_share", "mean_abs_torque", "mean_steps"):
            if key in result:
                print(f"  {key:<16} {result[key]:10.3f}")
        if args.video:
            print(f"  video            {result['video']}")
    return 0


def _plot(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="ddpg-jax plot", description=COMMANDS["plot"])
    parser.add_argument("run_dirs", type=Path, nargs="+", help="run directories")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--window", type=int, default=10, help="moving-average window in episodes")
    args = parser.parse_args(argv)
    if args.window < 1:
        raise ValueError(f"window={args.window!r} is invalid; allowed: an integer >= 1")
    from ddpg_jax.plotting import plot_runs

    print(f"wrote {plot_runs(args.run_dirs, args.out, window=args.window)}")
    return 0


def _parity(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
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

    config = Config.from_toml(args.config) if args.config else Config()
    overrides = {"buffer": args.buffer, "n_step": args.n_step}
    config = config.replace(**{k: v for k, v in overrides.items() if v is not None})
    report = run_parity(config, steps=args.steps, dtype=args.dtype, run_steps=args.run)
    print(json.dumps(report.to_dict(), indent=2) if args.json else format_report(report))
    return 0 if report.ok else 1


def _usage() -> str:
    lines = ["usage: ddpg-jax COMMAND [ARGS]  (ddpg-jax COMMAND --help for each)", "", "commands:"]
    lines += [f"  {name:<10} {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    handlers = {"train": _train, "evaluate": _evaluate, "plot": _plot, "parity": _parity}
    if command not in handlers:
        print(f"ddpg-jax: unknown command {command!r}; allowed: {', '.join(handlers)}", file=sys.stderr)
        return 2
    try:
        return handlers[command](rest)
    except ValueError as e:  # config, environment, run-dir and checkpoint errors
        print(f"ddpg-jax {command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ddpg-jax {command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
