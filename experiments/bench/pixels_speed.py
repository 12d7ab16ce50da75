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

With training, each round also measures the ceiling training can reach here: the rate of
the encoder's own matmuls (its three convolutions as the device loop computes them, over
patches, at the update's batch size, in a ``lax.scan``), and XLA's count of the FLOPs of
one device-loop step (the update included). Their quotient is the env steps/s that one
run cannot pass on this CPU, whatever the loop.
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


def device_trainers(runner, steps: int):
    """name -> a timed call (env steps/s) of 1 and 4 runs' compiled ``advance``."""
    import jax
    import numpy as np

    from ddpg_jax.ondevice import seed_keys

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


def conv_matmul_shapes(batch: int) -> list[tuple[int, int, int]]:
    """``(rows, depth, features)`` of the encoder's convolutions as matmuls over patches
    (``networks.Encoder`` with ``matmul_convs``): ``[batch * Ho * Wo, k * k * C] x [k * k * C, F]``."""
    from ddpg_jax.pixel_format import FRAMES, SIZE

    shapes, size, channels = [], SIZE, FRAMES
    for features, kernel, stride in ((32, 8, 4), (64, 4, 2), (64, 3, 1)):
        size = (size - kernel) // stride + 1
        shapes.append((batch * size * size, kernel * kernel * channels, features))
        channels = features
    return shapes


def matmul_ceiling(batch: int, length: int = 20):
    """A timed call (GFLOP/s) of ``length`` products of each of the encoder's matmul
    shapes, chained in one ``lax.scan`` (the device loop's setting): their FLOPs over
    their time."""
    import jax
    import jax.numpy as jnp

    shapes = conv_matmul_shapes(batch)
    xs = [jnp.full((m, k), 0.5, jnp.float32) for m, k, _ in shapes]
    ws = [jnp.full((k, f), 1.0 / k, jnp.float32) for _, k, f in shapes]

    def chain(xs, ws):
        def body(acc, _):
            # Each round's weights depend on the last round's products, so none is hoisted out
            # of the loop; the add touches the small weights only.
            outs = [x @ (w + acc) for x, w in zip(xs, ws, strict=True)]
            return sum(o[0, 0] for o in outs) * 1e-9, None
        return jax.lax.scan(body, jnp.float32(0), None, length=length)[0]

    fn = jax.jit(chain)
    jax.block_until_ready(fn(xs, ws))
    flop = length * sum(2 * m * k * f for m, k, f in shapes)

    def timed():
        t0 = time.perf_counter()
        jax.block_until_ready(fn(xs, ws))
        return flop / (time.perf_counter() - t0) / 1e9

    return timed


def device_step_flops(runner) -> float:
    """XLA's FLOP count of one step of one run's device loop past ``learning_starts``
    (the environment, the frame and the update)."""
    import jax

    from ddpg_jax.ondevice import seed_keys

    carry = jax.jit(jax.vmap(runner.init, in_axes=(0, None)))(seed_keys(range(1)), None)
    compiled = jax.jit(jax.vmap(lambda c: runner.advance(c, 1)[0])).lower(carry).compile()
    cost = compiled.cost_analysis()
    return float((cost[0] if isinstance(cost, list) else cost)["flops"])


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


def ceiling_lines(medians: dict[str, float], step_flops: float) -> str:
    ceiling = medians["matmul_gflops"] * 1e9 / step_flops
    host = medians["host_train"]
    return (f"\nOne device-loop step: {step_flops / 1e9:.2f} GFLOP (XLA's count, the update included); "
            f"the encoder's matmuls run at {medians['matmul_gflops']:.1f} GFLOP/s here, so one run "
            f"cannot pass {ceiling:.1f} env steps/s ({ceiling / host:.1f}x the host pixel path's "
            f"{host:.1f}; the goal of {GOAL:g}x needs {GOAL * host * step_flops / 1e9:.0f} GFLOP/s). "
            f"1 run trains at {medians['device_train_1'] * step_flops / 1e9:.1f} GFLOP/s, "
            f"{medians['device_train_1'] / ceiling:.0%} of that ceiling.")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--env-only", action="store_true")
    parser.add_argument("--out", type=Path, default=ROOT / "experiments/bench/results/pixels_speed.json")
    args = parser.parse_args()
    cfg = config(args.steps)
    t0 = time.perf_counter()
    timers, step_flops = {}, None
    if not args.env_only:
        from ddpg_jax.ondevice import make_runner

        runner = make_runner(cfg)
        timers = device_trainers(runner, args.steps)
        step_flops = device_step_flops(runner)
        timers["matmul_gflops"] = matmul_ceiling(cfg.batch_size)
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
              "goal_ratio": GOAL, "setup_and_compile_s": compile_s, "device_step_flops": step_flops,
              "encoder_matmul_shapes": None if args.env_only else conv_matmul_shapes(cfg.batch_size),
              "ceiling_steps_per_s": (None if args.env_only
                                      else medians["matmul_gflops"] * 1e9 / step_flops),
              "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                          "load_average": os.getloadavg()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    text = table(medians) + ("" if args.env_only else "\n" + ceiling_lines(medians, step_flops))
    args.out.with_suffix(".md").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
