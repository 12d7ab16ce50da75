"""Load a run's checkpoint and act with its policy in a plain Gymnasium loop.

``load_run`` returns the run's config, its train step and the checkpointed state; the
actor is ``ts.agent.act(actor_params, obs)``, an action in [-1, 1] that the loop scales to
the environment's bounds. Without --run-dir it first trains a short run to load.

    python examples/act_from_checkpoint.py --run-dir runs/Pendulum-v1-seed0
    python examples/act_from_checkpoint.py --train-steps 500 --episodes 1
"""

import argparse

import gymnasium as gym
import jax
import numpy as np

from ddpg_jax import Config, load_run, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", default=None, help="a run directory written by ddpg-jax train")
    parser.add_argument("--train-steps", type=int, default=2_000,
                        help="without --run-dir: train this many steps first")
    parser.add_argument("--episodes", type=int, default=3)
    args = parser.parse_args()

    run_dir = args.run_dir
    if run_dir is None:
        run_dir = "runs/example-checkpoint"
        train(Config(total_steps=args.train_steps, eval_every=0, hidden_sizes=(64, 64)), run_dir,
              overwrite=True, quiet=True)
    config, ts, state = load_run(run_dir)                       # the newest checkpoint
    act = jax.jit(ts.agent.act)

    env = gym.make(config.env_id)
    low, high = env.action_space.low, env.action_space.high
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=config.eval_seed + episode)
        total, done = 0.0, False
        while not done:
            a = np.asarray(act(state.agent.actor_params, obs[None].astype(np.float32)))[0]
            obs, reward, terminated, truncated, _ = env.step(low + (a + 1.0) / 2.0 * (high - low))
            total += float(reward)
            done = terminated or truncated
        print(f"episode {episode}: return {total:.1f}")
    env.close()


if __name__ == "__main__":
    main()
