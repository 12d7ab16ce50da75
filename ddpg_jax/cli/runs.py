"""``ddpg-jax evaluate | plot | export | parity | info``: what reads run directories (and
exports their actors), compares with the torch reference, or describes the setup."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ddpg_jax import compile_cache
from ddpg_jax.cli.args import COMMANDS, _Parser
from ddpg_jax.config import Config


def _cache_flag(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--compile-cache", default=None, metavar="DIR|off", help="JAX's persistent compilation cache (default: $DDPG_JAX_CACHE_DIR, else ~/.cache/ddpg_jax/jax-compilation-cache)")


def _evaluate(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax evaluate", description=COMMANDS["evaluate"] + "; it only reads the run directory")
    parser.add_argument("run_dir", type=Path, help="a run directory written by `ddpg-jax train`")
    parser.add_argument("--episodes", type=int, default=None, help="episodes (default: the run's eval_episodes)")
    parser.add_argument("--eval-seed", type=int, default=None, help="episode i starts from reset(seed=S+i) (default: the run's eval_seed)")
    parser.add_argument("--video", type=Path, default=None, help="also render one episode to this .gif or .mp4")
    parser.add_argument("--save-transitions", type=Path, default=None, metavar="FILE", help="also write the episodes' transitions (obs, action in [-1, 1], reward, next_obs, terminated, truncated) to this .npz: demonstrations for ddpg-jax train --demos FILE")
    parser.add_argument("--json", action="store_true", help="print the metrics as JSON")
    parser.add_argument("--checkpoint", type=Path, default=None, help="evaluate this checkpoint of the run (default: its newest)")
    _cache_flag(parser)
    args = parser.parse_args(argv)
    from ddpg_jax.run_evaluation import evaluate_run

    compile_cache.enable(args.compile_cache)
    result = evaluate_run(args.run_dir, checkpoint=args.checkpoint, episodes=args.episodes,
                          eval_seed=args.eval_seed, video=args.video,
                          save_transitions=args.save_transitions)
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=False))
        return 0
    print(f"{result['env_id']}: checkpoint {result['checkpoint']} (step {result['step']}), "
          f"{result['episodes']} episodes from seed {result['eval_seed']}")
    for key, value in result.items():
        if isinstance(value, float):
            print(f"  {key:<24} {value:10.3f}")
    if args.video:
        print(f"  {'video':<24} {result['video']}")
    if args.save_transitions:
        print(f"  {'transitions':<24} {result['transitions']}")
    return 0


def _plot(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax plot", description=COMMANDS["plot"])
    parser.add_argument("run_dirs", type=Path, nargs="+", help="run directories")
    parser.add_argument("--out", type=Path, default=None, help=(
        "the figure to write (.png, .pdf, .svg, ...); plot only reads the run directories "
        "(default: beside them: RUN_DIR.png for one run, e.g. runs/Pendulum-v1-seed0.png, "
        "plot.png beside the first run for several, e.g. runs/plot.png)"))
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


def _export(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax export", description=COMMANDS["export"] + " (obs -> the environment's action)")
    parser.add_argument("run_dir", type=Path, help="a run directory written by `ddpg-jax train` that finished training (its final checkpoint is exported)")
    parser.add_argument("--format", required=True, choices=["onnx", "numpy", "torch"], help="onnx: actor.onnx; numpy: actor.npz and controller.py (numpy only); torch: actor.pt (TorchScript of the torch reference's actor)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="the directory to write, with a README.md (default: RUN_DIR/export)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier export's files in --out (default: off)")
    args = parser.parse_args(argv)
    from ddpg_jax.export import export_run

    for path in export_run(args.run_dir, args.format, args.out, overwrite=args.overwrite):
        print(f"wrote {path}")
    return 0


def _robustness(argv: list[str]) -> int:
    parser = _Parser(prog="ddpg-jax robustness", description=COMMANDS["robustness"] + (
        "; writes robustness.csv, .json and .png and prints the table. On a JAX environment "
        "the whole grid is one compiled call; elsewhere Gymnasium wrappers"))
    parser.add_argument("run_dirs", type=Path, nargs="+", help="run directories of one environment that finished training (each one's final checkpoint is evaluated)")
    parser.add_argument("--grid", action="append", default=None, metavar="NAME=V1,V2,...", help=(
        "an axis and its values, once for a 1-D sweep, twice for a 2-D heatmap; NAME is obs_noise "
        "(sigma on each observation), action_noise (sigma on the [-1, 1] action), latency (steps "
        "the action is applied late) or, for Pendulum-v1, mass, length, gravity, max_torque "
        "(default: each of obs_noise=0,0.05,0.1,0.2, latency=0,1,2, action_noise=0,0.1,0.3 and, "
        "where the environment has them, mass=0.7,1,1.3, length=0.8,1,1.2 alone)"))
    parser.add_argument("--episodes", type=int, default=None, help="episodes per cell (default: the first run's eval_episodes)")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="where to write (default: RUN_DIR/robustness for one run, robustness/ beside the first run for several)")
    parser.add_argument("--gymnasium", action="store_true", help="evaluate in Gymnasium with wrappers even on a JAX environment (default: off)")
    parser.add_argument("--json", action="store_true", help="print robustness.json's contents instead of the table")
    _cache_flag(parser)
    args = parser.parse_args(argv)
    from ddpg_jax.robustness import evaluate_robustness

    compile_cache.enable(args.compile_cache)
    result = evaluate_robustness(args.run_dirs, args.grid, episodes=args.episodes, out=args.out,
                                 gymnasium=args.gymnasium)
    table = result.pop("table")
    if args.json:
        print(json.dumps(result, indent=2, allow_nan=False))
        return 0
    print(f"{result['env_id']}: {len(result['runs'])} run(s), {result['episodes']} episodes per "
          f"cell from seed {result['eval_seed']} ({result['path']})")
    print(table)
    for path in result["paths"]:
        print(f"wrote {path}")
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
    _cache_flag(parser)
    args = parser.parse_args(argv)
    if args.steps < 1:
        raise ValueError(f"steps={args.steps!r} is invalid; allowed: an integer >= 1")
    if args.run < 0:
        raise ValueError(f"run={args.run!r} is invalid; allowed: an integer >= 0")
    from ddpg_jax.parity import format_report, run_parity

    compile_cache.enable(args.compile_cache)
    config = Config.from_file(args.config) if args.config else Config()
    overrides = {"buffer": args.buffer, "n_step": args.n_step}
    config = config.replace(**{k: v for k, v in overrides.items() if v is not None})
    report = run_parity(config, steps=args.steps, dtype=args.dtype, run_steps=args.run)
    print(json.dumps(report.to_dict(), indent=2, allow_nan=False) if args.json
          else format_report(report))
    return 0 if report.ok else 1


def _info(argv: list[str]) -> int:
    argparse.ArgumentParser(prog="ddpg-jax info", description=COMMANDS["info"]).parse_args(argv)
    from ddpg_jax import host_devices
    from ddpg_jax.info import collect

    chosen = host_devices.configure()  # what a batched command chooses, before jax is imported
    found = collect()
    for name, version in found["versions"].items():
        print(f"{name:<13} {version or 'not installed'}")
    print(f"{'backend':<13} {found['backend']}")
    print(f"{'devices':<13} {', '.join(found['devices'])}")
    print(f"{'host devices':<13} {host_devices.describe(chosen)}; for the batched commands "
          "(train --on-device, train --seeds, sweep)")
    cache = found["compilation_cache"]
    print(f"{'compile cache':<13} {cache or f'off ({compile_cache.ENV_VAR}=off)'}")
    for loop, env_ids in found["environments"].items():
        print(f"{loop:<13} {', '.join(env_ids)}")
    return 0


