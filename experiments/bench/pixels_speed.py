"""Pixel Pendulum's speed: env steps/s of the host pixel path (``PixelFrames`` over
Gymnasium's pygame ``render()``) against ``--pixels --on-device`` (the frame drawn in JAX
inside the scan), on the same config, side by side in interleaved rounds.

Usage:
    python experiments/bench/pixels_speed.py [--rounds 2] [--steps 60] [--env-only] [--out FILE.json]

The config is ``experiments/envs/pendulum_pixels.toml`` shortened (buffer 2 000, no
evaluations or checkpoints). Each round times, in turn: the host loop training
(``ddpg_jax.loop.train`` in a fresh process, ``--steps`` steps after ``learning_starts``;
its rate after the first compiling step), the device loop training 1 run and 4 vmapped
runs (one compiled ``advance`` of ``--steps`` steps, timed after ``learning_starts``, so
every step updates), and the environment step's own cost under a random policy: the
host's ``PixelFrames.step`` and the JAX environment's step in a ``lax.scan`` (1 and 4
environments). ``--env-only`` times the environment rows alone (no CNN to compile). The
table reports medians over rounds; the ratio is device over host.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / "experiments" / "envs" / "pendulum_pixels.toml"
GOAL = 20.0  # the goal: device env steps/s over the host pixel path's

_HOST = """
import json, sys
from ddpg_jax.config import Config
from ddpg_jax.loop import train
config = Config.from_dict(json.loads(sys.argv[1]))
print(json.dumps(train(config, sys.argv[2], quiet=True, progress=False)["steps_per_second"]))
"""


def config(steps: int):
    from ddpg_jax.config import Config

    base = Config.from_file(CONFIG)
    return base.replace(buffer_size=2000, total_steps=base.learning_starts + steps, eval_every=0,
                        eval_episodes=1, checkpoint_every=0)


def host_train(cfg) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-c", _HOST, json.dumps(cfg.to_dict()), f"{tmp}/run"],
                             capture_output=True, text=True, check=True, cwd=ROOT,
                             env={**os.environ, "PYTHONPATH": str(ROOT)})
    return float(out.stdout.strip().splitlines()[-1])


def host_env(steps: int) -> float:
    import numpy as np

    from ddpg_jax.envs import make_env, pixels_id

    env, _ = make_env(pixels_id("Pendulum-v1"))
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-2, 2, 1).astype(np.float32))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - t0)


def device_trainers(cfg, steps: int):
    """name -> a timed call (env steps/s) of 1 and 4 runs' compiled ``advance``."""
    import jax
    import numpy as np

    from ddpg_jax.ondevice import make_runner, seed_keys

    runner = make_runner(cfg)
    out = {}
    for runs in (1, 4):
        init = jax.vmap(runner.init, in_axes=(0, None))
        carry = [jax.jit(init)(seed_keys(range(runs)), None)]
        fn = jax.jit(jax.vmap(lambda c: runner.advance(c, steps)[0]), donate_argnums=0)
        while int(np.asarray(carry[0].train.agent.step).min()) == 0:  # past learning_starts
            carry[0] = fn(carry[0])
        jax.block_until_ready(carry[0])

        def timed(fn=fn, carry=carry, runs=runs):
            t0 = time.perf_counter()
            carry[0] = jax.block_until_ready(fn(carry[0]))
            return runs * steps / (time.perf_counter() - t0)

        out[f"device_train_{runs}"] = timed
    return out


def device_envs(steps: int):
    """name -> a timed call (env steps/s) of the JAX pixel environment under a random
    policy in a ``lax.scan``, for 1 and 4 environments."""
    import jax

    from ddpg_jax.envs import make_jax_env, pixels_id

    env = make_jax_env(pixels_id("Pendulum-v1"))
    out = {}
    for n in (1, 4):
        def run(key, n=n):
            state, _ = jax.vmap(env.reset)(jax.random.split(key, n))

            def body(s, k):
                action = jax.random.uniform(k, (n, 1), minval=-2.0, maxval=2.0)
                return jax.vmap(env.step)(s, action)[0], None
            return jax.lax.scan(body, state, jax.random.split(key, steps))[0]

        fn = jax.jit(run)
        jax.block_until_ready(fn(jax.random.PRNGKey(0)))

        def timed(fn=fn, n=n):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(jax.random.PRNGKey(1)))
            return n * steps / (time.perf_counter() - t0)

        out[f"device_env_{n}"] = timed
    return out


def table(medians: dict[str, float]) -> str:
    host_e = medians["host_env"]
    rows = [("environment alone, 1 env (random policy)", host_e, medians["device_env_1"]),
            ("environment alone, 4 envs (aggregate)", host_e, medians["device_env_4"])]
    if "host_train" in medians:
        rows = [("training, 1 run", medians["host_train"], medians["device_train_1"]),
                ("training, 4 runs (aggregate)", medians["host_train"], medians["device_train_4"])] + rows
    lines = ["| what | host pixel path (env steps/s) | --pixels --on-device (env steps/s) | ratio |",
             "|---|---:|---:|---:|"]
    lines += [f"| {name} | {h:.1f} | {d:.1f} | {d / h:.1f}x |" for name, h, d in rows]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--env-only", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "experiments/bench/results/pixels_speed.json")
    args = parser.parse_args()
    cfg = config(args.steps)
    t0 = time.perf_counter()
    timers = {} if args.env_only else device_trainers(cfg, args.steps)
    timers.update(device_envs(4 * args.steps))
    compile_s = time.perf_counter() - t0
    rounds = []
    for r in range(args.rounds):
        got = {} if args.env_only else {"host_train": host_train(cfg)}
        got["host_env"] = host_env(args.steps)
        got.update({name: fn() for name, fn in timers.items()})
        rounds.append(got)
        print(f"round {r}: " + ", ".join(f"{k} {v:.1f}" for k, v in got.items()), file=sys.stderr)
    medians = {k: statistics.median(r[k] for r in rounds) for k in rounds[0]}
    result = {"config": {k: v for k, v in cfg.to_dict().items()
                         if k in ("pixels", "batch_size", "buffer_size", "hidden_sizes", "learning_starts")},
              "steps_per_call": args.steps, "rounds": rounds, "medians": medians,
              "ratio_train_1": (medians["device_train_1"] / medians["host_train"]
                                if "host_train" in medians else None),
              "ratio_env_1": medians["device_env_1"] / medians["host_env"],
              "goal_ratio": GOAL, "setup_and_compile_s": compile_s,
              "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                          "load_average": os.getloadavg()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    text = table(medians)
    args.out.with_suffix(".md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
