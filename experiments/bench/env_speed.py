"""Env steps/s of each JAX environment: the device loop against the host loop, 1 and 8
runs, each training and under a random policy (the environment step's own cost under the
same loop), in interleaved rounds.

Usage:
    python experiments/bench/env_speed.py [--env-ids ID ...] [--steps 200] [--rounds 2]
        [--rows ROW ...] [--out FILE.json]

Rows, per environment:
- ``host_random_1`` / ``host_random_8``: Gymnasium's environment (``gym.make``), and a
  ``SyncVectorEnv`` of 8 (the host vector loop's), under uniform random actions;
- ``host_train_1``: ``loop.train``'s rate (after its first, compiling step);
- ``host_train_8``: ``vector_loop.train_vector`` of seeds 0-7 (its aggregate rate, after
  the first step);
- ``device_random_1`` / ``device_random_8``: the JAX environment in ``lax.scan`` under
  ``vmap``, reset where an episode ends;
- ``device_train_1`` / ``device_train_8``: the on-device loop's compiled ``advance`` of
  vmapped runs, past ``learning_starts`` first.

Every device row is compiled by a first call outside the rounds (its time reported apart);
a host training row compiles in each call (the persistent compilation cache, on, makes
later rounds load it) and reports its rate after the first step. A round times every
(environment, row) in turn; the table gives medians over rounds. The config is the
default but ``learning_starts`` 100 and no evaluations; host training rows run 100 +
4 x ``--steps`` steps, so a ninth of their steps make no update. Pixel Pendulum has its
own benchmark (``pixels_speed.py``), with a convolutional network to compile.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp

from ddpg_jax import compile_cache
from ddpg_jax.config import Config
from ddpg_jax.envs import make_jax_env
from ddpg_jax.loop import train as host_train
from ddpg_jax.ondevice import make_runner, seed_keys

ROOT = Path(__file__).resolve().parents[2]
ENV_IDS = ("Pendulum-v1", "MountainCarContinuous-v0", "InvertedDoublePendulum-v5", "HalfCheetah-v5")
ROWS = ("host_random_1", "host_random_8", "host_train_1", "host_train_8", "device_random_1",
        "device_random_8", "device_train_1", "device_train_8")


def _timed(fn, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def device_random(env_id: str, runs: int, steps: int):
    """A timed call (env steps/s) of the environment alone under ``lax.scan`` and ``vmap``:
    uniform random actions, reset where an episode ends; and its compile time."""
    env = make_jax_env(env_id)
    low, high = jnp.asarray(env.spec.action_low), jnp.asarray(env.spec.action_high)

    def rollout(key):
        key, reset_key = jax.random.split(key)
        state, _ = env.reset(reset_key)

        def body(c, _):
            state, key = c
            key, action_key, reset_key = jax.random.split(key, 3)
            action = jax.random.uniform(action_key, low.shape, low.dtype, low, high)
            state, _, reward, terminated, truncated = env.step(state, action)
            fresh, _ = env.reset(reset_key)
            state = jax.tree.map(lambda a, b: jnp.where(terminated | truncated, a, b), fresh, state)
            return (state, key), reward

        return jax.lax.scan(body, (state, key), None, length=steps)[1].sum()

    fn = jax.jit(jax.vmap(rollout))
    _, compile_s = _timed(fn, seed_keys(range(runs)))
    calls = [0]

    def timed():
        calls[0] += 1
        _, run_s = _timed(fn, seed_keys(range(100 * calls[0], 100 * calls[0] + runs)))
        return runs * steps / run_s

    return timed, compile_s


def device_train(config: Config, runs: int, steps: int):
    """A timed call of ``runner.advance`` of ``runs`` vmapped runs (the first call, which
    compiles, takes them past ``learning_starts``); and its compile time."""
    runner = make_runner(config)
    carry = [jax.jit(jax.vmap(runner.init, in_axes=(0, None)))(seed_keys(range(runs)), None)]
    fn = jax.jit(jax.vmap(lambda c: runner.advance(c, steps)[0]), donate_argnums=0)
    carry[0], compile_s = _timed(fn, carry[0])

    def timed():
        carry[0], run_s = _timed(fn, carry[0])
        return runs * steps / run_s

    return timed, compile_s


def host_random(env_id: str, runs: int, steps: int):
    """A timed call of Gymnasium's environment (``runs`` 1) or a ``SyncVectorEnv`` of
    ``runs`` under uniform random actions (the vector env resets by itself)."""
    if runs == 1:
        env = gym.make(env_id)
        env.reset(seed=0)
        env.action_space.seed(0)
    else:
        env = gym.vector.SyncVectorEnv([lambda: gym.make(env_id) for _ in range(runs)],
                                       autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
        env.reset(seed=list(range(runs)))
        env.action_space.seed(0)

    def timed():
        start = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(env.action_space.sample())
            if runs == 1 and (terminated or truncated):
                env.reset()
        return runs * steps / (time.perf_counter() - start)

    return timed, 0.0


def host_training(config: Config, runs: int):
    """A timed call of the host loop (1 run) or the host vector loop (seeds 0..runs-1)."""
    from ddpg_jax.ondevice.batch import combinations
    from ddpg_jax.vector_loop import train_vector

    def timed():
        with tempfile.TemporaryDirectory() as run_dir:
            if runs == 1:
                return host_train(config, Path(run_dir) / "run", quiet=True, progress=False)["steps_per_second"]
            configs, names = combinations(config, list(range(runs)), {})
            out = train_vector(configs, Path(run_dir), names, quiet=True, progress=False)
            return out[0]["steps_per_second"] * runs

    return timed, 0.0


def make_row(name: str, env_id: str, steps: int):
    """``(timed call, compile seconds)`` of one of ``ROWS`` for ``env_id``."""
    config = Config(env_id=env_id, learning_starts=100, warmup_steps=100, eval_every=0,
                    eval_episodes=1, checkpoint_every=0)
    kind, runs = name.rsplit("_", 1)
    runs = int(runs)
    if kind == "host_random":
        return host_random(env_id, runs, 10 * steps)
    if kind == "host_train":
        return host_training(config.replace(total_steps=100 + 4 * steps), runs)
    if kind == "device_random":
        return device_random(env_id, runs, steps)
    return device_train(config, runs, steps)


def table(medians: dict, compiles: dict) -> str:
    lines = ["| environment | loop | random policy, 1 | random policy, 8 | training, 1 run | "
             "training, 8 runs | device's first call (compile), train 1 / 8 |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    fmt = lambda v: "-" if v is None else f"{v:.0f}"  # noqa: E731
    for env_id, got in medians.items():
        for loop in ("host", "device"):
            c = compiles[env_id]
            first = (f"{c.get('device_train_1', 0):.0f} s / {c.get('device_train_8', 0):.0f} s"
                     if loop == "device" else "")
            lines.append(f"| {env_id} | {loop} | {fmt(got.get(f'{loop}_random_1'))} | "
                         f"{fmt(got.get(f'{loop}_random_8'))} | {fmt(got.get(f'{loop}_train_1'))} | "
                         f"{fmt(got.get(f'{loop}_train_8'))} | {first} |")
    ratio = ["", "Device over host, training: " + "; ".join(
        f"{e} {g['device_train_1'] / g['host_train_1']:.2f}x (1 run), "
        f"{g['device_train_8'] / g['host_train_8']:.2f}x (8 runs)"
        for e, g in medians.items() if all(k in g for k in ("device_train_1", "host_train_1",
                                                               "device_train_8", "host_train_8")))]
    return "\n".join(lines + ratio) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-ids", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS,
                        help="the variants to time (default: all)")
    parser.add_argument("--out", type=Path, default=ROOT / "experiments/bench/results/env_speed.json")
    args = parser.parse_args()
    compile_cache.enable()
    timers, compiles = {}, {}
    for env_id in args.env_ids:
        compiles[env_id] = {}
        for name in args.rows:
            timers[(env_id, name)], compiles[env_id][name] = make_row(name, env_id, args.steps)
            print(f"ready: {env_id} {name} (first call {compiles[env_id][name]:.0f} s)",
                  file=sys.stderr, flush=True)
    rounds = []
    for r in range(args.rounds):
        got = {}
        for (env_id, name), fn in timers.items():
            got.setdefault(env_id, {})[name] = fn()
            print(f"round {r}: {env_id} {name} {got[env_id][name]:.0f} env steps/s",
                  file=sys.stderr, flush=True)
        rounds.append(got)
    medians = {e: {n: statistics.median(rd[e][n] for rd in rounds) for n in rounds[0][e]}
               for e in rounds[0]}
    result = {"command": "python experiments/bench/env_speed.py " + " ".join(sys.argv[1:]),
              "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                          "load_average_at_end": os.getloadavg()},
              "backend": jax.default_backend(), "devices": len(jax.devices()), "steps": args.steps,
              "rounds": rounds, "medians": medians, "first_call_seconds": compiles}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    text = table(medians, compiles)
    args.out.with_suffix(".md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
