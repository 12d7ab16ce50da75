"""Train 8 seeds in one compiled call on the device and plot their IQM curve with a 95% band.

The whole run, environment included, is ``lax.scan`` over the train step; ``train_many``
vmaps it over the seeds' keys (and shards the runs axis when JAX sees several devices).

    python examples/many_seeds.py                    # 8 seeds, 20 000 steps: many_seeds.png
    python examples/many_seeds.py --seeds 2 --total-steps 400 --out /tmp/band.png
"""

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ddpg_jax import Config
from ddpg_jax.ondevice import seed_keys, train_many
from ddpg_jax.stats import iqm_curve_band


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=8, help="seeds 0 .. N-1")
    parser.add_argument("--total-steps", type=int, default=Config.total_steps)
    parser.add_argument("--hidden", type=int, default=256, help="width of both hidden layers")
    parser.add_argument("--eval-episodes", type=int, default=Config.eval_episodes)
    parser.add_argument("--out", default="many_seeds.png")
    args = parser.parse_args()

    config = Config(total_steps=args.total_steps, hidden_sizes=(args.hidden, args.hidden),
                    eval_every=min(1_000, args.total_steps), eval_episodes=args.eval_episodes)
    result = train_many(config, seed_keys(range(args.seeds)))   # one compiled call
    steps = np.asarray(result.eval_steps[0])                    # [evaluations]
    curves = np.asarray(result.eval.returns).mean(axis=-1)      # [seeds, evaluations]
    mid, low, high = iqm_curve_band(curves)

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.fill_between(steps, low, high, alpha=0.3, label="95% stratified-bootstrap band")
    ax.plot(steps, mid, label=f"IQM over {args.seeds} seeds")
    ax.set(xlabel="env steps", ylabel="evaluation return", title=config.env_id)
    ax.legend()
    fig.savefig(args.out, dpi=120, bbox_inches="tight")
    print(f"final IQM {mid[-1]:.1f} [{low[-1]:.1f}, {high[-1]:.1f}] over {args.seeds} seeds; wrote {args.out}")


if __name__ == "__main__":
    main()
