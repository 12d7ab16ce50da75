"""How far rounding alone carries a run of prioritized updates, in torch and in JAX.

Prioritized replay feeds each update's TD errors back into the next batches' importance
weights: ``p = |δ| + ε`` with ``δ = y - Q`` a difference of two nearly equal numbers for
the items the critic fits best, and every weight of a batch is divided by the weight
of its lowest-priority item. A rounding error in such a ``δ`` is therefore a large
relative error in ``p`` and moves a whole batch's weights. This script measures what
that does, for ``--updates`` updates on the parity data (``ddpg_jax.parity``), as the
worst relative difference over every parameter, target, Adam moment and ``p^α``:

- torch float64 against torch float64 started one ulp away (one critic weight moved to
  the next float64): the sensitivity of the algorithm itself, no second implementation;
- torch float32 against torch float64: what float32 rounding does on its own;
- JAX against torch in float64 and in float32 (``parity.compare_updates``).

Every run updates on the slots of the first (torch float64, drawing its own slots from
the JAX buffer's stratification uniforms, ``replay.prioritized.stratified_uniforms``);
the row "moved" counts the slots that the second run's own draw, from its own
priorities, would have put elsewhere. ``--buffer uniform`` shows the same columns
without the priority feedback::

    python experiments/parity/per_drift.py --hidden 64 64 --n-step 3 --buffer-size 700
    python experiments/parity/per_drift.py --hidden 256 256 --n-step 3 --json per_drift.json
    python experiments/parity/per_drift.py --hidden 256 256 --n-step 3 --run 2000
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np
import torch

from ddpg_jax import parity, torch_ref
from ddpg_jax.agent import make_agent
from ddpg_jax.config import Config
from ddpg_jax.replay.prioritized import stratified_uniforms
from ddpg_jax.torch_ref import convert


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--buffer", choices=["prioritized", "uniform"], default="prioritized")
    parser.add_argument("--n-step", type=int, default=1)
    parser.add_argument("--buffer-size", type=int, default=100_000)
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run", type=int, default=0, metavar="ENV_STEPS",
                        help="instead: a float64 training run of this many steps, per-episode "
                             "returns of JAX, torch and torch started one ulp away, all on the "
                             "draws the JAX run recorded")
    parser.add_argument("--json", default=None, help="also write the table to this JSON file")
    args = parser.parse_args()
    torch.set_num_threads(1)
    config = Config(hidden_sizes=tuple(args.hidden), seed=args.seed, buffer=args.buffer,
                    n_step=args.n_step, buffer_size=args.buffer_size)
    if args.run:
        return training_run(config, args.run, args.json)
    marks = sorted({m for m in (1, 10, 50, 100, 250, 500, args.updates) if m <= args.updates})
    data = parity.collect_transitions(config, max(1000, config.batch_size), config.seed)
    obs_dim, act_dim = data["obs"].shape[1], data["action"].shape[1]
    # One float32 initial state, exact in float64 too.
    agent = make_agent(config, obs_dim, act_dim)
    initial = jax.tree.map(np.array, jax.jit(agent.init)(jax.random.PRNGKey(config.seed)))
    base_key = jax.random.PRNGKey(config.seed + 1)

    def run_torch(dtype, nudged: bool = False, follow: list | None = None):
        """Updates a torch reference; returns its states at the marks, the slots it used,
        and how many slots its own draw put elsewhere than ``follow`` (which it uses)."""
        ref = torch_ref.DDPG(config, obs_dim, act_dim, dtype)
        convert.load_agent_state(ref, initial)
        if nudged:
            nudge(ref)
        buffer = ref.replay_buffer
        for i in range(len(data["reward"])):
            buffer.push(data["obs"][i], data["action"][i], data["reward"][i], data["next_obs"][i],
                        data["done"][i], episode_end=bool(data["episode_end"][i]))
        if config.buffer == "prioritized":
            parity.prime_torch_priorities(ref, config.per_eps)  # as compare_updates does
        generator = torch.Generator().manual_seed(config.seed)
        out, used, mismatches = {}, [], 0
        for k in range(1, args.updates + 1):
            if config.buffer == "prioritized":
                u = stratified_uniforms(jax.random.fold_in(base_key, k), config.batch_size)
                slots = buffer.find(torch.from_numpy(np.array(u)).to(dtype))
            else:
                slots = buffer.draw(generator, config.batch_size)
            if follow is not None:
                mismatches += int((slots != follow[k - 1]).sum())
                slots = follow[k - 1]
            used.append(slots)
            ref.learn(slots)
            if k in marks:
                with jax.enable_x64(True):
                    state = parity.flatten_state(convert.agent_state_from_torch(ref))
                if config.buffer == "prioritized":
                    state["priorities p^a"] = buffer.powered().numpy()
                out[k] = state
        return out, used, mismatches

    def worst(a: dict, b: dict) -> float:
        return max(parity.difference(a[n], b[n])[1] for n in a if n != "updates")

    t64, slots, _ = run_torch(torch.float64)
    nudged, _, nudged_moved = run_torch(torch.float64, nudged=True, follow=slots)
    t32, _, t32_moved = run_torch(torch.float32, follow=slots)
    columns = {
        "torch64 vs torch64+1ulp": {m: worst(nudged[m], t64[m]) for m in marks},
        "torch32 vs torch64": {m: worst(t32[m], t64[m]) for m in marks},
    }
    moved = {"torch64 vs torch64+1ulp": nudged_moved, "torch32 vs torch64": t32_moved}
    for dtype in ("float64", "float32"):
        name = f"jax vs torch, {dtype}"
        reports = {m: parity.compare_updates(config, steps=m, dtype=dtype) for m in marks}
        # Over the same arrays as the torch columns (not the per-update losses and weights).
        columns[name] = {m: max(row.stages[m][1] for row in r.rows if row.name in t64[m] and row.name != "updates")
                         for m, r in reports.items()}
        moved[name] = reports[marks[-1]].slot_mismatches

    print(f"hidden {config.hidden_sizes}, {parity.describe_replay(config)}, buffer_size {config.buffer_size}, "
          f"seed {config.seed}; worst rel over all parameters, Adam moments"
          + (" and p^a" if config.buffer == "prioritized" else ""))
    print(f"{'updates':>8}" + "".join(f"  {c:>24}" for c in columns))
    for m in marks:
        print(f"{m:>8}" + "".join(f"  {columns[c][m]:>24.2e}" for c in columns))
    if config.buffer == "prioritized":
        draws = args.updates * config.batch_size
        print(f"{'moved':>8}" + "".join(f"  {moved[c]:>24}" for c in columns)
              + f"   (slots, of {draws}, that the second run's own draw puts elsewhere)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"config": {"hidden_sizes": list(config.hidden_sizes), "buffer": config.buffer,
                                  "n_step": config.n_step, "buffer_size": config.buffer_size,
                                  "seed": config.seed},
                       "columns": {c: {str(m): v for m, v in col.items()} for c, col in columns.items()},
                       "slots_moved": moved, "draws": args.updates * config.batch_size},
                      f, indent=2)


def nudge(ref) -> None:
    """Moves the torch critic's first weight to the next float."""
    with torch.no_grad():
        w = ref.critic.fc1.weight
        w[0, 0] = torch.nextafter(w[0, 0], torch.tensor(np.inf, dtype=w.dtype))


def training_run(config: Config, steps: int, json_path: str | None) -> None:
    """Per-episode returns of a float64 training run: JAX, torch, and torch one ulp away."""
    torch.set_num_threads(1)
    with jax.enable_x64(True):
        spec, initial, _, jax_returns, recorded = parity.run_jax_recorded(config, steps, jax.numpy.float64)
        runs = {}
        for name, nudged in (("torch", False), ("torch+1ulp", True)):
            ref = torch_ref.DDPG(config, spec.obs_dim, spec.act_dim, torch.float64)
            convert.load_agent_state(ref, initial)
            if nudged:
                nudge(ref)
            draws = parity.ReplayedDraws(recorded, torch.float64)
            runs[name] = torch_ref.train(config, steps=steps, dtype=torch.float64, agent=ref,
                                         draws=draws).episode_returns
    print(f"hidden {config.hidden_sizes}, {parity.describe_replay(config)}, float64 training run of {steps} steps; "
          "rel = |a - torch| / |torch| per episode")
    print(f"{'episode':>7}  {'jax':>12}  {'torch':>12}  {'torch+1ulp':>12}  {'rel jax':>9}  {'rel +1ulp':>9}")
    rows = []
    for i, (j, t, u) in enumerate(zip(jax_returns, runs["torch"], runs["torch+1ulp"], strict=True)):
        rows.append({"episode": i + 1, "jax": j, "torch": t, "torch+1ulp": u,
                     "rel_jax": abs(j - t) / abs(t), "rel_1ulp": abs(u - t) / abs(t)})
        r = rows[-1]
        print(f"{i + 1:>7}  {j:12.4f}  {t:12.4f}  {u:12.4f}  {r['rel_jax']:9.2e}  {r['rel_1ulp']:9.2e}")
    if json_path:
        with open(json_path, "w") as f:
            json.dump({"config": {"hidden_sizes": list(config.hidden_sizes), "buffer": config.buffer,
                                  "n_step": config.n_step, "seed": config.seed, "steps": steps},
                       "episodes": rows}, f, indent=2)


if __name__ == "__main__":
    main()
