"""Environment steps per second of the torch reference's host loop, beside the JAX one.

``torch_steps_per_second`` is the piece for ``train_speed.py``: the torch reference's
training loop (``ddpg_jax.torch_ref.train``) for ``steps`` environment steps. Run as a
script, it also times the JAX fused step under the same host protocol (compilation
excluded), interleaving the two, and prints medians and the ratio JAX/torch::

    python experiments/bench/torch_speed.py --steps 1000 --repeats 3 [--threads 1]

Both loops include the first ``learning_starts`` steps, which do not update.
"""

from __future__ import annotations

import argparse
import statistics
import time

import jax
import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.envs import make_env, scale_action
from ddpg_jax.train_step import make_train_step


def torch_steps_per_second(config: Config, steps: int, threads: int | None = None) -> float:
    """Env steps/s of ``torch_ref.train`` (float32) for ``steps`` steps; ``threads`` sets
    torch's intra-op threads for the run (None: torch's default)."""
    from ddpg_jax import torch_ref

    return torch_ref.train(config, steps=steps, threads=threads).steps_per_second


def jax_steps_per_second(config: Config, steps: int) -> float:
    """Env steps/s of the JAX fused step under the host loop's protocol (as ``loop.train``,
    without evaluations or files), compiled before the clock starts."""
    env, spec = make_env(config.env_id)
    ts = make_train_step(config, spec.obs_dim, spec.act_dim)
    state = jax.jit(ts.init)(jax.random.PRNGKey(config.seed))
    obs, _ = env.reset(seed=config.seed)
    env.action_space.seed(config.seed)
    state, action = jax.jit(ts.first_action)(state, obs)
    packed = ts.pack(obs, np.asarray(action), 0.0, obs, False, False, obs)
    step = jax.jit(ts.step, donate_argnums=0).lower(state, packed).compile()
    start = time.perf_counter()
    for _ in range(steps):
        a = np.asarray(action)
        next_obs, reward, terminated, truncated, _ = env.step(
            scale_action(a, spec.action_low, spec.action_high))
        policy_obs = env.reset()[0] if terminated or truncated else next_obs
        state, action, _ = step(state, ts.pack(obs, a, reward, next_obs, terminated, truncated, policy_obs))
        obs = policy_obs
    jax.block_until_ready(action)
    seconds = time.perf_counter() - start
    env.close()
    return steps / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--hidden", type=int, nargs="+", default=None, help="hidden sizes (default: the config's)")
    args = parser.parse_args()
    config = Config() if args.hidden is None else Config(hidden_sizes=tuple(args.hidden))
    jax_rates, torch_rates = [], []
    for _ in range(args.repeats):
        jax_rates.append(jax_steps_per_second(config, args.steps))
        torch_rates.append(torch_steps_per_second(config, args.steps, args.threads))
    j, t = statistics.median(jax_rates), statistics.median(torch_rates)
    print(f"hidden {config.hidden_sizes}, batch {config.batch_size}, {args.steps} steps x {args.repeats}")
    print(f"JAX fused step   {j:8.1f} env steps/s (median of {', '.join(f'{r:.0f}' for r in jax_rates)})")
    print(f"torch reference  {t:8.1f} env steps/s (median of {', '.join(f'{r:.0f}' for r in torch_rates)}; "
          f"threads {args.threads or 'default'})")
    print(f"ratio JAX/torch  {j / t:8.2f}")


if __name__ == "__main__":
    main()
