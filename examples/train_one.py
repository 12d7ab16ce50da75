"""Train one DDPG run on Pendulum-v1 in the host loop and print its final evaluation.

    python examples/train_one.py                      # the defaults: 20 000 steps
    python examples/train_one.py --total-steps 2000 --run-dir runs/short
"""

import argparse

from ddpg_jax import Config, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--total-steps", type=int, default=Config.total_steps)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hidden", type=int, default=256, help="width of both hidden layers")
    parser.add_argument("--run-dir", default="runs/example-one")
    args = parser.parse_args()

    config = Config(seed=args.seed, total_steps=args.total_steps, hidden_sizes=(args.hidden, args.hidden),
                    eval_every=min(1_000, args.total_steps), checkpoint_every=min(1_000, args.total_steps))
    result = train(config, args.run_dir, overwrite=True, quiet=True)
    print(f"{args.run_dir}: final evaluation {result['mean_return']:.1f} ± {result['std_return']:.1f} "
          f"over {len(result['returns'])} episodes")


if __name__ == "__main__":
    main()
