"""A small sweep from Python: a 2 x 2 grid of learning rates, 2 seeds a trial, then its report.

The sweep file is written here as text; ``load_spec`` checks it before anything runs,
``run_sweep`` trains the trials (those that share their sizes as one on-device batch) into
an SQLite study in the sweep's directory, and ``write_report`` writes README.md and figures.
Needs the ``sweep`` extra (Optuna). Rerun it and the finished trials are kept.

    python examples/small_sweep.py                   # 2 000 steps a run: sweeps/example/
    python examples/small_sweep.py --total-steps 200 --dir /tmp/sweep
"""

import argparse
from pathlib import Path

from ddpg_jax.sweep.report import write_report
from ddpg_jax.sweep.spec import load_spec
from ddpg_jax.sweep.storage import default_url
from ddpg_jax.sweep.worker import run_sweep

SWEEP = """\
[sweep]
name = "example"
sampler = "grid"
seeds = "0-1"
total_steps = {total_steps}
metric = "final_return"

[base]
eval_every = {eval_every}
eval_episodes = {eval_episodes}
hidden_sizes = [{hidden}, {hidden}]

[space]
actor_lr = [1e-4, 3e-4]
critic_lr = [1e-3, 3e-4]
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-steps", type=int, default=2_000)
    parser.add_argument("--hidden", type=int, default=256, help="width of both hidden layers")
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--dir", type=Path, default=Path("sweeps/example"))
    args = parser.parse_args()

    args.dir.mkdir(parents=True, exist_ok=True)
    path = args.dir / "example.toml"
    path.write_text(SWEEP.format(total_steps=args.total_steps, eval_every=max(args.total_steps // 4, 1),
                                 eval_episodes=args.eval_episodes, hidden=args.hidden))
    spec = load_spec(path)
    result = run_sweep(spec, args.dir, default_url(args.dir), quiet=True, progress=False)
    best = result["best"]
    print(f"{result['complete']} trials complete; best trial {best['number']}: {best['value']:.1f} "
          f"with {best['params']}")
    print(f"report: {write_report(args.dir)}")


if __name__ == "__main__":
    main()
