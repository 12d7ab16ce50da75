"""On-device training speed: env steps/s of 1 run, and aggregate of 8 and 32 vmapped runs
(on one CPU device and with the runs axis sharded over 2 host devices), against the host
loop measured in the same rounds.

Usage:
    python experiments/bench/ondevice_speed.py [--rounds 3] [--out FILE.json]

Two worker processes hold the compiled on-device segments: one with the default single
CPU device, one with ``XLA_FLAGS=--xla_force_host_platform_device_count=2`` (the runs axis
``NamedSharding(mesh, P("runs"))``). Each round times every variant once, in turn, and the
host loop (``ddpg_jax.loop.train``, same config, evaluations off, its rate after the first
compiling step) in a fresh process; the table reports medians over rounds. Compile time
(ahead-of-time ``lower().compile()`` of the segment) is reported apart. All timed segments
run after ``learning_starts``, so every step updates.

The default config (Pendulum-v1, batch 128, hidden 256-256, buffer 100 000). The share of
the machine's batched-matmul rate: XLA's FLOPs of one train step (``ts.step``) times the
aggregate env steps/s, over the rate of a jitted chain of ``[R, 128, 256] x [R, 256, 256]``
products with R = 8. The rate the 8-run goal (``GOAL_8_RUNS`` env steps/s) needs is set
beside two ceilings measured in the same rounds: that batched-matmul rate, and numpy's
(OpenBLAS, all cores) on one 2048 x 2048 x 2048 product, the most favourable shape for a
BLAS, as a bound on what any kernel reaches on the machine. A step's overhead is its
time beyond the update alone, timed two ways: dispatched from Python one update at a
time (async), and 300 updates inside one ``lax.scan`` (no dispatch at all).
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

ROOT = Path(__file__).resolve().parents[2]
# (name, runs, steps per timed call, sharded over 2 host devices)
VARIANTS = [("device_1", 1, 1500, False), ("device_8", 8, 400, False),
            ("device_8_sharded", 8, 400, True), ("device_32", 32, 120, False),
            ("device_32_sharded", 32, 120, True)]
GOAL_8_RUNS = 870  # aggregate env steps/s of 8 vmapped runs, the on-device issue's goal on 2 cores

_LOOP = """
import json, sys
from ddpg_jax.config import Config
from ddpg_jax.loop import train
config = Config.from_dict(json.loads(sys.argv[1]))
print(json.dumps(train(config, sys.argv[2], quiet=True, progress=False)["steps_per_second"]))
"""


def worker(sharded: bool) -> None:
    """Compiles this process's variants, then answers ``NAME`` lines with a JSON timing."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ddpg_jax.config import Config
    from ddpg_jax.ondevice import make_runner, runs_sharding, seed_keys
    from ddpg_jax.replay import Batch
    from ddpg_jax.train_step import EnvTransition

    config = Config()
    runner = make_runner(config)
    ready = {}
    for name, runs, steps, shard in VARIANTS:
        if shard != sharded:
            continue
        if runs == 1:
            carry = jax.jit(runner.init)(jax.random.PRNGKey(0))
            fn = jax.jit(lambda c, n=steps: runner.advance(c, n)[0], donate_argnums=0)
        else:
            sharding = runs_sharding(runs) if sharded else None
            carry = jax.jit(jax.vmap(runner.init, in_axes=(0, None)))(seed_keys(range(runs)), None)
            if sharding is not None:
                carry = jax.device_put(carry, sharding)
            fn = jax.jit(jax.vmap(lambda c, n=steps: runner.advance(c, n)[0]), donate_argnums=0,
                         out_shardings=sharding)
        t0 = time.perf_counter()
        fn = fn.lower(carry).compile()
        compile_s = time.perf_counter() - t0
        while int(np.asarray(carry.train.agent.step).min()) == 0:  # past learning_starts
            carry = fn(carry)
        jax.block_until_ready(carry)
        ready[name] = [fn, carry, runs, steps, compile_s]
    extra = {}
    if not sharded:
        ts = runner.ts
        state = jax.jit(ts.init)(jax.random.PRNGKey(0))
        x = EnvTransition(jnp.ones(3), jnp.zeros(1), jnp.zeros(()), jnp.ones(3), jnp.zeros(()), jnp.zeros(()))
        cost = jax.jit(ts.step).lower(state, x, jnp.ones(3)).compile().cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        extra["step_flops"] = float(cost["flops"])  # with learning on (the cond's taken branch)
        update = jax.jit(ts.agent.update, donate_argnums=1)
        rng = np.random.default_rng(0)
        batch = Batch(*(jnp.asarray(rng.normal(size=s), jnp.float32)
                        for s in ((128, 3), (128, 1), (128,), (128, 3), (128,))))
        agent = [jax.jit(ts.init)(jax.random.PRNGKey(1)).agent]
        agent[0], _ = update(jax.random.PRNGKey(0), agent[0], batch)

        def update_chain(a):  # the same update in a scan: its arithmetic without dispatch
            def body(a, _):
                return ts.agent.update(jax.random.PRNGKey(0), a, batch)[0], None
            return jax.lax.scan(body, a, None, length=300)[0]

        update_scan = jax.jit(update_chain, donate_argnums=0).lower(agent[0]).compile()
        agent[0] = update_scan(agent[0])
    print(json.dumps({"ready": sorted(ready), **extra}), flush=True)
    for line in sys.stdin:
        name = line.strip()
        if name == "matmul":
            print(json.dumps({"matmul_gflops": batched_matmul_gflops()}), flush=True)
            continue
        if name == "blas":
            print(json.dumps({"blas_gflops": blas_gflops()}), flush=True)
            continue
        if name == "update":  # the arithmetic alone: updates with async dispatch
            t0 = time.perf_counter()
            for _ in range(300):
                agent[0], _ = update(jax.random.PRNGKey(0), agent[0], batch)
            jax.block_until_ready(agent[0])
            update_us = (time.perf_counter() - t0) / 300 * 1e6
            t0 = time.perf_counter()
            agent[0] = update_scan(agent[0])
            jax.block_until_ready(agent[0])
            print(json.dumps({"update_us": update_us, "update_scan_us": (time.perf_counter() - t0) / 300 * 1e6}),
                  flush=True)
            continue
        fn, carry, runs, steps, compile_s = ready[name]
        t0 = time.perf_counter()
        carry = fn(carry)
        jax.block_until_ready(carry)
        seconds = time.perf_counter() - t0
        ready[name][1] = carry
        print(json.dumps({"sps": runs * steps / seconds, "compile_s": compile_s}), flush=True)


def matmul_probe(runs: int = 8, n: int = 100):
    """The batched-matmul probe: ``(chain, x, w, flop)``, where ``chain(x, w)`` (not yet
    jitted) is ``n`` products ``[runs, 128, 256] x [runs, 256, 256]`` in a ``lax.scan``,
    and ``flop`` its floating-point operations."""
    import jax
    import jax.numpy as jnp

    x = jnp.ones((runs, 128, 256), jnp.float32)
    w = jnp.full((runs, 256, 256), 1.0 / 256, jnp.float32)

    def chain(x, w):
        return jax.lax.scan(lambda c, _: (jnp.einsum("rbi,rij->rbj", c, w), None), x, None, length=n)[0]

    return chain, x, w, n * runs * 2 * 128 * 256 * 256


def batched_matmul_gflops(runs: int = 8, n: int = 100) -> float:
    import jax

    chain, x, w, flop = matmul_probe(runs, n)
    chain = jax.jit(chain)
    chain(x, w).block_until_ready()
    t0 = time.perf_counter()
    chain(x, w).block_until_ready()
    return flop / (time.perf_counter() - t0) / 1e9


def blas_gflops(n: int = 2048, repeats: int = 3) -> float:
    """numpy's rate on one ``n``-cubed float32 product, the best of ``repeats``."""
    import numpy as np

    a = np.random.default_rng(0).random((n, n), np.float32)
    a @ a
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ a
        best = min(best, time.perf_counter() - t0)
    time.sleep(0.5)  # BLAS threads spin for a while after a product: let them park first
    return 2 * n**3 / best / 1e9


def start_worker(sharded: bool) -> tuple[subprocess.Popen, dict]:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu"}
    if sharded:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    proc = subprocess.Popen([sys.executable, __file__, "--worker", "sharded" if sharded else "plain"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
    return proc, json.loads(proc.stdout.readline())


def ask(proc: subprocess.Popen, name: str) -> dict:
    proc.stdin.write(name + "\n")
    proc.stdin.flush()
    return json.loads(proc.stdout.readline())


def host_loop_sps(steps: int, workdir: str, name: str) -> float:
    from ddpg_jax.config import Config

    config = Config(total_steps=steps, eval_every=0, eval_episodes=1, checkpoint_every=0)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", _LOOP, json.dumps(config.to_dict()),
                          str(Path(workdir) / name)], env=env, capture_output=True, text=True,
                         check=True, cwd=workdir)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--loop-steps", type=int, default=2000)
    parser.add_argument("--worker", choices=["plain", "sharded"], default=None)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "ondevice_speed.json")
    args = parser.parse_args()
    if args.worker:
        return worker(args.worker == "sharded")
    import numpy as np

    plain, info = start_worker(False)
    sharded, _ = start_worker(True)
    rows: dict[str, list[float]] = {"host_loop": [], "matmul_gflops": [], "blas_gflops": [], "update_us": [],
                                    "update_scan_us": []}
    compile_s: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as workdir:
        for r in range(args.rounds):
            rows["host_loop"].append(host_loop_sps(args.loop_steps, workdir, f"loop{r}"))
            for name, _, _, shard in VARIANTS:
                got = ask(sharded if shard else plain, name)
                rows.setdefault(name, []).append(got["sps"])
                compile_s[name] = got["compile_s"]
            rows["matmul_gflops"].append(ask(plain, "matmul")["matmul_gflops"])
            rows["blas_gflops"].append(ask(plain, "blas")["blas_gflops"])
            got = ask(plain, "update")
            rows["update_us"].append(got["update_us"])
            rows["update_scan_us"].append(got["update_scan_us"])
            print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in rows.items()),
                  flush=True)
    for proc in (plain, sharded):
        proc.stdin.close()
        proc.wait()
    med = {k: float(np.median(v)) for k, v in rows.items()}
    flops = info["step_flops"]
    best8 = max(med["device_8"], med["device_8_sharded"])
    # Per round: the 8-run rate against the matmul rate measured in the same round.
    shares = [flops * max(a, b) / 1e9 / m for a, b, m in
              zip(rows["device_8"], rows["device_8_sharded"], rows["matmul_gflops"], strict=True)]
    summary = {
        "runs8_share_of_batched_matmul_rate_per_round": shares,
        "device_1_overhead_us_per_step_beyond_update": 1e6 / med["device_1"] - med["update_us"],
        "host_loop_overhead_us_per_step_beyond_update": 1e6 / med["host_loop"] - med["update_us"],
        # Against the update in a scan, per round (the dispatched update swings with the host's speed).
        "device_1_overhead_us_per_step_beyond_update_in_scan_per_round": [
            1e6 / d - u for d, u in zip(rows["device_1"], rows["update_scan_us"], strict=True)],
        "device_1_over_host_loop": med["device_1"] / med["host_loop"],
        "step_gflop": flops / 1e9,
        "runs8_gflops_achieved": flops * best8 / 1e9,
        "runs8_share_of_batched_matmul_rate": flops * best8 / 1e9 / med["matmul_gflops"],
        "runs8_goal_env_steps_per_second": GOAL_8_RUNS,
        "runs8_goal_gflops_needed": flops * GOAL_8_RUNS / 1e9,
        "runs8_goal_share_of_batched_matmul_rate": flops * GOAL_8_RUNS / 1e9 / med["matmul_gflops"],
        "runs8_goal_share_of_blas_rate": flops * GOAL_8_RUNS / 1e9 / med["blas_gflops"],
        "device_1_us_per_step": 1e6 / med["device_1"],
        "host_loop_us_per_step": 1e6 / med["host_loop"],
    }
    out = {
        "machine": {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
                    "load_average": os.getloadavg()},
        "config": "defaults (Pendulum-v1, batch 128, hidden 256-256, buffer 100 000)",
        "rounds": args.rounds, "medians_env_steps_per_second": med, "compile_seconds": compile_s,
        "summary": summary, "all": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\n{'variant':<36}{'env steps/s':>12}{'compile s':>11}")
    print("-" * 59)
    labels = [("host loop (1 run)", "host_loop"), ("on device, 1 run", "device_1"),
              ("on device, 8 runs, 1 device", "device_8"), ("on device, 8 runs, 2 host devices", "device_8_sharded"),
              ("on device, 32 runs, 1 device", "device_32"),
              ("on device, 32 runs, 2 host devices", "device_32_sharded")]
    for label, key in labels:
        c = compile_s.get(key)
        print(f"{label:<36}{med[key]:>12.0f}{'' if c is None else format(c, '.1f'):>11}")
    print(f"\n1 run on device / host loop: {summary['device_1_over_host_loop']:.2f}x; "
          f"8 runs reach {summary['runs8_gflops_achieved']:.0f} GFLOP/s = "
          f"{summary['runs8_share_of_batched_matmul_rate']:.0%} of the batched-matmul rate "
          f"({med['matmul_gflops']:.0f} GFLOP/s; per round "
          f"{', '.join(format(x, '.0%') for x in shares)}); per step beyond the update alone "
          f"({med['update_us']:.0f} µs): host loop "
          f"{summary['host_loop_overhead_us_per_step_beyond_update']:.0f} µs, on device "
          f"{summary['device_1_overhead_us_per_step_beyond_update']:.0f} µs, on device beyond the update "
          f"in a scan ({med['update_scan_us']:.0f} µs) per round "
          f"{', '.join(format(x, '.0f') for x in summary['device_1_overhead_us_per_step_beyond_update_in_scan_per_round'])} µs; "
          f"load average {out['machine']['load_average']}")
    print(f"the 8-run goal of {GOAL_8_RUNS} env steps/s needs {summary['runs8_goal_gflops_needed']:.0f} "
          f"GFLOP/s: {summary['runs8_goal_share_of_batched_matmul_rate']:.0%} of the batched-matmul rate "
          f"and {summary['runs8_goal_share_of_blas_rate']:.0%} of numpy's on a 2048-cubed product "
          f"({med['blas_gflops']:.0f} GFLOP/s)")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
