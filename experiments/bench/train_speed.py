"""Training speed on this machine: the host loop, the fused step alone, its FLOPs, and the
share of the machine's matmul rate it reaches.

Usage:
    python experiments/bench/train_speed.py [--rounds 5] [--loop-steps 3000] [--out FILE.json]
        [--baseline DIR]

``--baseline DIR`` also times the host loop of another checkout of the package (e.g.
``git worktree add /tmp/before COMMIT``), in the same rounds, and reports after / before.

Everything is measured in this run, interleaved round by round (these machines are
noisy), and the table reports medians:

- host loop: env steps/s of ``ddpg_jax.loop.train`` with the default config (Pendulum-v1,
  batch 128, 256-256), after the first (compiling) step, evaluations excluded;
- the host loop's protocol alone (``envs.step_env`` and the jitted step, no files), with
  the step called through the packed vector and through the pytree;
- fused step: µs per jitted call (add + sample + update + next action) with the
  environment left out, synchronising on the action each step as the loop does: through
  one flat packed vector (``packed_step`` below, the host loop's way until the pytree
  call measured as fast), and with the transition as a pytree of seven numpy arrays
  (``TrainStep.step``, what the loop does);
- update only: µs per ``agent.update`` with async dispatch (the arithmetic alone);
- FLOPs of one fused step from XLA's cost analysis, and the matmul rate of this machine
  (a jitted chain of [128, 256] x [256, 256] products, XLA's own kernel);
- the torch reference's host loop (when torch and ``ddpg_jax.torch_ref`` are installed),
  and the ratio JAX / torch.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.replay import Batch
from ddpg_jax.train_step import EnvTransition, train_step_for

ROOT = Path(__file__).resolve().parents[2]


def fused_step_us(step, state, inputs, n):
    """µs per call of ``step(state, *inputs[i])``, synchronising on the action."""
    for i in range(n):
        state, action, _ = step(state, *inputs[i % len(inputs)])
        np.asarray(action)
    t0 = time.perf_counter()
    for i in range(n):
        state, action, _ = step(state, *inputs[i % len(inputs)])
        np.asarray(action)
    return state, (time.perf_counter() - t0) / n * 1e6


class PackedStep(NamedTuple):
    pack: Any
    step: Any


def packed_step(ts) -> PackedStep:
    """The alternative the loop measured against: ``[obs, action, reward, next_obs,
    terminated, truncated, policy_obs]`` as one float32 vector, unpacked inside the jit."""
    o, a = ts.agent.obs_dim, ts.agent.act_dim
    bounds = np.cumsum([0, o, a, 1, o, 1, 1, o])

    def pack(*values):
        out = np.empty((bounds[-1],), np.float32)
        for value, lo, hi in zip(values, bounds[:-1], bounds[1:]):
            out[lo:hi] = value
        return out

    def step(state, packed):
        obs, action, reward, next_obs, term, trunc, policy = (
            packed[lo:hi] for lo, hi in zip(bounds[:-1], bounds[1:]))
        return ts.step(state, EnvTransition(obs, action, reward[0], next_obs, term[0], trunc[0]), policy)

    return PackedStep(pack, step)


def protocol_sps(ts, host, state, variant, steps):
    """Env steps/s of the host loop's protocol alone (``envs.step_env`` and one jitted call
    per step, no files or evaluations), crossing into the step as one packed vector or as
    the pytree: the choice the loop makes. Returns ``(state, steps/s)``."""
    from ddpg_jax.envs import make_env, step_env

    env, spec = make_env("Pendulum-v1")
    obs, _ = env.reset(seed=0)
    first = jax.jit(ts.first_action)
    state, action, _ = first(state, obs)
    call = (jax.jit(host.step, donate_argnums=0) if variant == "packed"
            else jax.jit(ts.step, donate_argnums=0))
    t0 = None
    for i in range(steps + 20):
        if i == 20:  # compiled and warm
            t0 = time.perf_counter()
        a = np.asarray(action)
        out = step_env(env, spec, a)
        if variant == "packed":
            state, action, _ = call(state, host.pack(obs, a, out.reward, out.next_obs, out.terminated,
                                                     out.truncated, out.policy_obs))
        else:
            transition = EnvTransition(obs, a, np.float32(out.reward), out.next_obs,
                                       np.float32(out.terminated), np.float32(out.truncated))
            state, action, _ = call(state, transition, out.policy_obs)
        obs = out.policy_obs
    np.asarray(action)
    env.close()
    return state, steps / (time.perf_counter() - t0)


def update_us(update, agent_state, batch, n):
    key = jax.random.PRNGKey(0)  # DDPG's update draws nothing from it
    t0 = time.perf_counter()
    for _ in range(n):
        agent_state, _ = update(key, agent_state, batch)
    jax.block_until_ready(agent_state)
    return agent_state, (time.perf_counter() - t0) / n * 1e6


def matmul_gflops(n=400):
    x = jnp.ones((128, 256), jnp.float32)
    w = jnp.full((256, 256), 1.0 / 256, jnp.float32)

    @jax.jit
    def chain(x, w):
        return jax.lax.scan(lambda c, _: (c @ w, None), x, None, length=n)[0]

    chain(x, w).block_until_ready()
    t0 = time.perf_counter()
    chain(x, w).block_until_ready()
    return n * 2 * 128 * 256 * 256 / (time.perf_counter() - t0) / 1e9


_LOOP = """
import json, sys
from ddpg_jax.config import Config
from ddpg_jax.loop import train
config = Config.from_dict(json.loads(sys.argv[1]))
print(json.dumps(train(config, sys.argv[2], quiet=True, progress=False)["steps_per_second"]))
"""


def host_loop_sps(config, workdir, name, tree=ROOT):
    """The host loop's env steps/s, in a fresh process importing the package from ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", _LOOP, json.dumps(config.to_dict()),
                          str(Path(workdir) / name)], env=env, capture_output=True, text=True,
                         check=True, cwd=workdir)
    return float(out.stdout.strip().splitlines()[-1])


def torch_loop_sps(config):
    try:
        from ddpg_jax import torch_ref
    except ImportError:
        return None
    if not hasattr(torch_ref, "benchmark_steps_per_second"):
        return None
    return torch_ref.benchmark_steps_per_second(config)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--loop-steps", type=int, default=3000)
    parser.add_argument("--step-calls", type=int, default=300)
    parser.add_argument("--no-torch", action="store_true")
    parser.add_argument("--baseline", type=Path, default=None,
                        help="another checkout whose host loop is timed in the same rounds")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "train_speed.json")
    args = parser.parse_args()

    config = Config()
    loop_config = config.replace(total_steps=args.loop_steps, eval_every=0, eval_episodes=1)
    ts = train_step_for(config, 3, 1)
    host = packed_step(ts)
    step = jax.jit(host.step, donate_argnums=0)
    tree_step = jax.jit(ts.step, donate_argnums=0)
    update = jax.jit(ts.agent.update, donate_argnums=1)
    rng = np.random.default_rng(0)
    raw = [(rng.normal(size=3).astype(np.float32), rng.uniform(-1, 1, 1).astype(np.float32),
            np.float32(-rng.random()), rng.normal(size=3).astype(np.float32), np.float32(0.0),
            np.float32(0.0), rng.normal(size=3).astype(np.float32)) for _ in range(64)]
    packed = [(host.pack(*r),) for r in raw]
    trees = [(EnvTransition(*r[:6]), r[6]) for r in raw]
    state = ts.init(jax.random.PRNGKey(0))
    # Fill past learning_starts so every timed call does a full update.
    for i in range(config.learning_starts + 10):
        state, *_ = step(state, *packed[i % 64])
    tree_state = jax.tree.map(jnp.copy, state)
    cost = step.lower(state, *packed[0]).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    flops = float(cost["flops"])
    B = config.batch_size
    batch = Batch(jnp.asarray(rng.normal(size=(B, 3)), jnp.float32),
                  jnp.asarray(rng.uniform(-1, 1, (B, 1)), jnp.float32),
                  jnp.asarray(-rng.random(B), jnp.float32),
                  jnp.asarray(rng.normal(size=(B, 3)), jnp.float32),
                  jnp.full((B,), 0.99, jnp.float32))
    agent_state = ts.init(jax.random.PRNGKey(1)).agent
    agent_state, _ = update_us(update, agent_state, batch, 20)

    rows = {"host_loop_sps": [], "baseline_host_loop_sps": [], "protocol_packed_sps": [],
            "protocol_pytree_sps": [], "fused_step_us": [], "pytree_step_us": [], "update_us": [],
            "matmul_gflops": [], "torch_loop_sps": []}
    proto = {v: jax.tree.map(jnp.copy, state) for v in ("packed", "pytree")}
    with tempfile.TemporaryDirectory() as workdir:
        for r in range(args.rounds):
            state, us = fused_step_us(step, state, packed, args.step_calls)
            rows["fused_step_us"].append(us)
            tree_state, us = fused_step_us(tree_step, tree_state, trees, args.step_calls)
            rows["pytree_step_us"].append(us)
            for variant in ("packed", "pytree") if r % 2 == 0 else ("pytree", "packed"):
                proto[variant], sps = protocol_sps(ts, host, proto[variant], variant, args.step_calls)
                rows[f"protocol_{variant}_sps"].append(sps)
            agent_state, us = update_us(update, agent_state, batch, args.step_calls)
            rows["update_us"].append(us)
            rows["matmul_gflops"].append(matmul_gflops())
            rows["host_loop_sps"].append(host_loop_sps(loop_config, workdir, f"jax{r}"))
            if args.baseline:
                rows["baseline_host_loop_sps"].append(
                    host_loop_sps(loop_config, workdir, f"base{r}", args.baseline))
            if not args.no_torch:
                sps = torch_loop_sps(loop_config)
                if sps is not None:
                    rows["torch_loop_sps"].append(sps)
            print(f"round {r + 1}/{args.rounds}: " + ", ".join(
                f"{k} {v[-1]:.1f}" for k, v in rows.items() if v), flush=True)

    med = {k: float(np.median(v)) for k, v in rows.items() if v}
    med["step_gflop"] = flops / 1e9
    med["step_gflops_achieved"] = flops / (med["fused_step_us"] * 1e-6) / 1e9
    med["update_gflops_achieved"] = flops / (med["update_us"] * 1e-6) / 1e9
    med["share_of_matmul_rate"] = med["step_gflops_achieved"] / med["matmul_gflops"]
    if "baseline_host_loop_sps" in med:
        med["host_loop_over_baseline"] = med["host_loop_sps"] / med["baseline_host_loop_sps"]
    med["pytree_over_packed"] = med["pytree_step_us"] / med["fused_step_us"]
    med["protocol_pytree_over_packed"] = med["protocol_pytree_sps"] / med["protocol_packed_sps"]
    if "torch_loop_sps" in med:
        med["jax_over_torch"] = med["host_loop_sps"] / med["torch_loop_sps"]
    out = {
        "machine": {"processor": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "jax": jax.__version__,
                    "xla_flags": os.environ.get("XLA_FLAGS", "")},
        "config": "defaults (Pendulum-v1, batch 128, hidden 256-256, buffer 100 000)",
        "rounds": args.rounds, "baseline": str(args.baseline) if args.baseline else None,
        "load_average": os.getloadavg(), "medians": med, "all": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")

    print()
    print(f"{'measure':<34}{'median':>12}")
    print("-" * 46)
    labels = [
        ("host loop, env steps/s", "host_loop_sps", "{:.0f}"),
        ("baseline host loop, env steps/s", "baseline_host_loop_sps", "{:.0f}"),
        ("host loop / baseline", "host_loop_over_baseline", "{:.3f}x"),
        ("torch reference loop, env steps/s", "torch_loop_sps", "{:.0f}"),
        ("JAX / torch", "jax_over_torch", "{:.2f}x"),
        ("fused step, packed (no env), µs", "fused_step_us", "{:.0f}"),
        ("fused step, pytree (no env), µs", "pytree_step_us", "{:.0f}"),
        ("pytree / packed", "pytree_over_packed", "{:.3f}x"),
        ("env + step, packed, env steps/s", "protocol_packed_sps", "{:.0f}"),
        ("env + step, pytree, env steps/s", "protocol_pytree_sps", "{:.0f}"),
        ("env + step, pytree / packed", "protocol_pytree_over_packed", "{:.3f}x"),
        ("update only (async), µs", "update_us", "{:.0f}"),
        ("FLOPs per fused step (XLA), GFLOP", "step_gflop", "{:.4f}"),
        ("fused step achieves, GFLOP/s", "step_gflops_achieved", "{:.1f}"),
        ("machine matmul rate, GFLOP/s", "matmul_gflops", "{:.1f}"),
        ("share of matmul rate", "share_of_matmul_rate", "{:.0%}"),
    ]
    for label, key, fmt in labels:
        if key in med:
            print(f"{label:<34}{fmt.format(med[key]):>12}")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
