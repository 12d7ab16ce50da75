"""How far float32 rounding alone carries a run of updates, in torch and in JAX.

For ``--updates`` updates on the parity batch stream, prints the worst relative
difference (as in ``ddpg_jax.parity``) over every parameter, target and Adam moment of

- torch float32 against torch float64: what float32 rounding does on its own;
- JAX float32 against torch float32: what the parity check can expect at best.

When the first grows past the float32 tolerance, no two float32 implementations can meet
it, and only the float64 comparison says anything about the algorithm::

    python experiments/parity/float32_drift.py --hidden 256 256 --updates 500
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np
import torch

from ddpg_jax import torch_ref
from ddpg_jax.agent import make_agent
from ddpg_jax.config import Config
from ddpg_jax.parity import collect_transitions, difference, flatten_state
from ddpg_jax.replay import Batch
from ddpg_jax.torch_ref import convert


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = Config(hidden_sizes=tuple(args.hidden), seed=args.seed, bootstrap_on_truncation=False)
    data = collect_transitions(config, 1000, config.seed)
    stream = np.random.default_rng([config.seed, 2]).integers(0, 1000, (args.updates, config.batch_size))
    marks = sorted({m for m in (10, 50, 100, 250, 500, args.updates) if m <= args.updates})
    obs_dim, act_dim = data["obs"].shape[1], data["action"].shape[1]

    agent = make_agent(config, obs_dim, act_dim)
    initial = jax.tree.map(np.array, jax.jit(agent.init)(jax.random.PRNGKey(config.seed)))

    def run_torch(dtype):
        ref = torch_ref.DDPG(config, obs_dim, act_dim, dtype)
        convert.load_agent_state(ref, initial)
        out = {}
        for k, idx in enumerate(stream, 1):
            t = {n: torch.from_numpy(v[idx]).to(dtype) for n, v in data.items()}
            ref.update(torch_ref.Batch(t["obs"], t["action"], t["reward"][:, None], t["next_obs"],
                                       t["done"][:, None]))
            if k in marks:
                with jax.enable_x64(True):
                    out[k] = flatten_state(convert.agent_state_from_torch(ref))
        return out

    def run_jax():
        update, state, out = jax.jit(agent.update), initial, {}
        for k, idx in enumerate(stream, 1):
            batch = Batch(*(jnp.asarray(data[n][idx], jnp.float32) for n in ("obs", "action", "reward", "next_obs")),
                          discount=config.gamma * (1.0 - jnp.asarray(data["done"][idx], jnp.float32)))
            state, _ = update(jax.random.PRNGKey(0), state, batch)  # DDPG draws nothing
            if k in marks:
                out[k] = flatten_state(state)
        return out

    t32, t64, j32 = run_torch(torch.float32), run_torch(torch.float64), run_jax()

    def worst(a, b):
        return max(difference(a[n], b[n])[1] for n in a if n != "updates")

    print(f"hidden {config.hidden_sizes}, seed {config.seed}; worst rel over all parameters and moments")
    print(f"{'updates':>8}  {'torch32 vs torch64':>18}  {'jax32 vs torch32':>16}")
    for m in marks:
        print(f"{m:>8}  {worst(t32[m], t64[m]):>18.2e}  {worst(j32[m], t32[m]):>16.2e}")


if __name__ == "__main__":
    main()
