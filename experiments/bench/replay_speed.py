"""Replay speed: the prioritized fused train step against the uniform one, and the cost of
sampling as the capacity grows.

Usage:
    python experiments/bench/replay_speed.py [--rounds 5] [--calls 200] [--out FILE.json]

Everything is measured in this run, variants interleaved round by round (these machines
are noisy); the tables report medians over rounds. Buffers are full (every slot written,
random priorities), so the sum tree and the data are as large as they get.

1. Fused train step (add + sample + update + priorities + next action), batch 128,
   capacity 100 000, 256-256 networks, µs per jitted call, synchronising on the action
   each step as the host loop does: uniform and prioritized, n = 1 and n = 3. The
   variants run in interleaved chunks of 50 calls; the ratios are medians over chunks of
   the ratio to the neighbouring chunk of the other variant.
2. Replay operations alone at capacities 10k / 100k / 1M, batch 128, µs per call:
   ``sample`` (uniform and prioritized), and prioritized ``add + sample +
   set_priorities`` (one jitted call, donated state). Also per operation inside one
   jitted ``lax.scan`` of many iterations (donated), which leaves out the per-call
   dispatch: the cost an on-device loop would pay.
3. Sum-tree fanout 2 / 4 / 8 / 16: a find and an update of 128 leaves per iteration
   inside a ``lax.scan``, at the same capacities.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.replay import Transition, make_prioritized_buffer, make_uniform_buffer
from ddpg_jax.replay.prioritized import PrioritizedState
from ddpg_jax.replay.ring import RingState
from ddpg_jax.replay.sum_tree import make_sum_tree
from ddpg_jax.train_step import host_transition, train_step_for

OBS, ACT = 3, 1
BATCH = 128


def full_data(capacity: int, rng) -> Transition:
    f = np.float32
    end = (np.arange(capacity) % 200 == 199).astype(f)
    return Transition(
        obs=jnp.asarray(rng.normal(size=(capacity, OBS)).astype(f)),
        action=jnp.asarray(rng.uniform(-1, 1, (capacity, ACT)).astype(f)),
        reward=jnp.asarray(-rng.random(capacity).astype(f)),
        next_obs=jnp.asarray(rng.normal(size=(capacity, OBS)).astype(f)),
        terminated=jnp.zeros(capacity, f),
        episode_end=jnp.asarray(end),
    )


def full_state(buffer, capacity: int, rng, alpha: float = 0.6):
    """A full buffer: every slot written, random priorities for the prioritized kind."""
    ring = RingState(full_data(capacity, rng), jnp.zeros((), jnp.int32),
                     jnp.asarray(capacity, jnp.int32))
    if not buffer.prioritized:
        return ring
    tree_fns = make_sum_tree(capacity)
    p = rng.uniform(0.01, 2.0, capacity).astype(np.float32)
    tree = jax.jit(tree_fns.update)(tree_fns.init(), jnp.arange(capacity), jnp.asarray(p**alpha))
    return PrioritizedState(ring, tree, jnp.asarray(p.max()))


def item(rng) -> Transition:
    f = np.float32
    return Transition(jnp.asarray(rng.normal(size=OBS).astype(f)),
                      jnp.asarray(rng.uniform(-1, 1, ACT).astype(f)), jnp.asarray(f(-0.5)),
                      jnp.asarray(rng.normal(size=OBS).astype(f)), jnp.asarray(f(0)),
                      jnp.asarray(f(0)))


def fused_variants(rng):
    """name -> run(calls) returning µs per call; each keeps its own donated state."""
    variants = {}
    for name, kw in [("uniform n=1", {}), ("prioritized n=1", {"buffer": "prioritized"}),
                     ("uniform n=3", {"n_step": 3}),
                     ("prioritized n=3", {"buffer": "prioritized", "n_step": 3})]:
        config = Config(buffer_size=100_000, batch_size=BATCH, **kw)
        ts = train_step_for(config, OBS, ACT)
        step = jax.jit(ts.step, donate_argnums=0)
        state = jax.jit(ts.init)(jax.random.PRNGKey(0))
        state = state._replace(buffer=full_state(ts.buffer, 100_000, rng))
        packed = [(host_transition(rng.normal(size=OBS), rng.uniform(-1, 1, ACT), -rng.random(),
                                   rng.normal(size=OBS), 0.0, i % 200 == 199),
                   rng.normal(size=OBS).astype(np.float32)) for i in range(64)]
        holder = {"state": state, "i": 0}

        def run(calls, holder=holder, step=step, packed=packed):
            s, i = holder["state"], holder["i"]
            for _ in range(5):  # settle caches after the other variants ran
                s, a, _ = step(s, *packed[i % 64])
                i += 1
            np.asarray(a)
            t0 = time.perf_counter()
            for _ in range(calls):
                s, a, _ = step(s, *packed[i % 64])
                i += 1
                np.asarray(a)  # the host loop waits for each action
            holder["state"], holder["i"] = s, i
            return (time.perf_counter() - t0) / calls * 1e6

        variants[name] = run
    return variants


def replay_variants(capacity: int, calls: int, rng):
    uni = make_uniform_buffer(capacity)
    per = make_prioritized_buffer(capacity)
    new = item(rng)
    td = jnp.asarray(rng.random(BATCH).astype(np.float32))

    def sample_call(buf):
        @jax.jit
        def f(state, key):
            key, k = jax.random.split(key)
            out = buf.sample(k, state, BATCH, 100)
            return key, (out.indices, out.weights, out.experience)

        def g(holder):
            holder["key"], out = f(holder["state"], holder["key"])
            return holder, out
        return g

    def per_cycle_impl(state, key):
        key, k = jax.random.split(key)
        state = per.add(state, new)
        out = per.sample(k, state, BATCH, 100)
        state = per.set_priorities(state, out.indices, td + 1e-6)
        return state, key, out.experience.reward

    per_cycle = jax.jit(per_cycle_impl, donate_argnums=0)

    def cycle(holder):
        holder["state"], holder["key"], out = per_cycle(holder["state"], holder["key"])
        return holder, out

    def scanned(kind, iters=200):
        buf = per if kind != "uniform sample" else uni

        def body(carry, k):
            state, acc = carry
            if kind == "prioritized add+sample+set":
                state = buf.add(state, new)
            out = buf.sample(k, state, BATCH, 100)
            used = out.experience.reward.sum() + out.weights.sum()
            if kind == "prioritized add+sample+set":
                # As in the train step, everything read from the sample is used before
                # the priorities change (otherwise XLA keeps a copy of the old tree).
                state = buf.set_priorities(state, out.indices, td + 1e-6 + 0.0 * used)
            return (state, acc + used), None

        def scan_loop(state, key):
            return jax.lax.scan(body, (state, 0.0), jax.random.split(key, iters))[0]

        loop = jax.jit(scan_loop, donate_argnums=0)  # in place, as an on-device loop runs

        def g(holder):
            holder["state"], acc = loop(holder["state"], holder["key"])
            return holder, acc
        return g, iters

    holders = {
        "uniform": {"state": full_state(uni, capacity, rng), "key": jax.random.PRNGKey(1)},
        "prioritized": {"state": full_state(per, capacity, rng), "key": jax.random.PRNGKey(2)},
        "cycle": {"state": full_state(per, capacity, rng), "key": jax.random.PRNGKey(3)},
    }
    scan_u, iters = scanned("uniform sample")
    scan_p, _ = scanned("prioritized sample")
    scan_c, _ = scanned("prioritized add+sample+set")
    scan_holders = {k: {"state": full_state(uni if k == "u" else per, capacity, rng),
                        "key": jax.random.PRNGKey(4)} for k in ("u", "p", "c")}

    def timed(fn, holder, n):
        for _ in range(5):
            holder, out = fn(holder)
        jax.block_until_ready(out)
        t0 = time.perf_counter()
        for _ in range(n):
            holder, out = fn(holder)
            jax.block_until_ready(out)
        return (time.perf_counter() - t0) / n * 1e6

    return {
        "uniform sample": lambda: timed(sample_call(uni), holders["uniform"], calls),
        "prioritized sample": lambda: timed(sample_call(per), holders["prioritized"], calls),
        "prioritized add+sample+set": lambda: timed(cycle, holders["cycle"], calls),
        "in scan: uniform sample": lambda: timed(scan_u, scan_holders["u"], 5) / iters,
        "in scan: prioritized sample": lambda: timed(scan_p, scan_holders["p"], 5) / iters,
        "in scan: prioritized add+sample+set": lambda: timed(scan_c, scan_holders["c"], 5) / iters,
    }


def fanout_variants(capacity: int, rng, iters: int = 200):
    """Sum-tree fanouts: µs per (find B targets + update B leaves) inside a lax.scan."""
    variants = {}
    for fanout in (2, 4, 8, 16):
        tree_fns = make_sum_tree(capacity, fanout)
        p = jnp.asarray(rng.uniform(0.01, 2.0, capacity).astype(np.float32))
        tree = jax.jit(tree_fns.update)(tree_fns.init(), jnp.arange(capacity), p)

        def body(tree, k, tree_fns=tree_fns):
            u_key, p_key = jax.random.split(k)
            targets = jax.random.uniform(u_key, (BATCH,)) * tree_fns.total(tree)
            idx = tree_fns.find(tree, targets)
            return tree_fns.update(tree, idx, jax.random.uniform(p_key, (BATCH,)) + 0.01), None

        loop = jax.jit(lambda tree, key, body=body: jax.lax.scan(
            body, tree, jax.random.split(key, iters))[0], donate_argnums=0)
        holder = {"tree": loop(tree, jax.random.PRNGKey(0))}

        def run(holder=holder, loop=loop):
            t0 = time.perf_counter()
            holder["tree"] = jax.block_until_ready(loop(holder["tree"], jax.random.PRNGKey(1)))
            return (time.perf_counter() - t0) / iters * 1e6

        variants[f"fanout {fanout}"] = run
    return variants


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=200, help="calls per replay timing")
    parser.add_argument("--fused-chunks", type=int, default=8, help="fused chunks per round")
    parser.add_argument("--chunk-calls", type=int, default=50, help="fused calls per chunk")
    parser.add_argument("--capacities", type=int, nargs="+", default=[10_000, 100_000, 1_000_000])
    parser.add_argument("--out", type=Path,
                        default=Path(__file__).parent / "results" / "replay_speed.json")
    args = parser.parse_args()
    rng = np.random.default_rng(0)

    fused = fused_variants(rng)
    replay = {c: replay_variants(c, args.calls, rng) for c in args.capacities}
    fanouts = {c: fanout_variants(c, rng) for c in args.capacities}
    fused_times = {k: [] for k in fused}
    replay_times = {c: {k: [] for k in v} for c, v in replay.items()}
    fanout_times = {c: {k: [] for k in v} for c, v in fanouts.items()}
    for r in range(args.rounds):
        # Short interleaved chunks, so that every variant sees the same machine load.
        for _ in range(args.fused_chunks):
            for k, run in fused.items():
                fused_times[k].append(run(args.chunk_calls))
        for c, variants in replay.items():
            for k, run in variants.items():
                replay_times[c][k].append(run())
        for c, variants in fanouts.items():
            for k, run in variants.items():
                fanout_times[c][k].append(run())
        print(f"round {r + 1}/{args.rounds} done", flush=True)

    med = {k: float(np.median(v)) for k, v in fused_times.items()}

    def paired(a, b):  # median over chunks of the ratio of neighbouring chunks
        return float(np.median(np.asarray(fused_times[a]) / np.asarray(fused_times[b])))

    ratios = {"prioritized/uniform n=1": paired("prioritized n=1", "uniform n=1"),
              "prioritized/uniform n=3": paired("prioritized n=3", "uniform n=3"),
              "uniform n=3/uniform n=1": paired("uniform n=3", "uniform n=1")}
    print("\nFused train step, batch 128, capacity 100 000 (median µs per call)")
    print(f"{'variant':<20}{'µs':>10}")
    for k, v in med.items():
        print(f"{k:<20}{v:>10.0f}")
    for k, v in ratios.items():
        print(f"{k:<28}{v:>8.3f}  (median of paired chunk ratios)")

    print("\nReplay operations, batch 128 (median µs)")
    names = list(next(iter(replay_times.values())))
    print(f"{'operation':<38}" + "".join(f"{c:>12,d}" for c in args.capacities))
    rmed = {c: {k: float(np.median(v)) for k, v in d.items()} for c, d in replay_times.items()}
    for k in names:
        print(f"{k:<38}" + "".join(f"{rmed[c][k]:>12.1f}" for c in args.capacities))

    print("\nSum tree fanout: find + update of 128 leaves inside lax.scan (median µs)")
    fmed = {c: {k: float(np.median(v)) for k, v in d.items()} for c, d in fanout_times.items()}
    print(f"{'fanout':<38}" + "".join(f"{c:>12,d}" for c in args.capacities))
    for k in next(iter(fmed.values())):
        print(f"{k:<38}" + "".join(f"{fmed[c][k]:>12.1f}" for c in args.capacities))

    out = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpus": os.cpu_count(), "jax": jax.__version__,
                    "load_average_at_end": os.getloadavg()},
        "rounds": args.rounds, "calls_per_round": args.calls,
        "fused_step_us": {"median": med, "all": fused_times},
        "fused_step_ratios": ratios,
        "replay_us": {str(c): {"median": rmed[c], "all": replay_times[c]} for c in args.capacities},
        "sum_tree_fanout_us": {str(c): {"median": fmed[c], "all": fanout_times[c]}
                               for c in args.capacities},
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
