"""Env steps/s of the MJX tasks: the device loop (1 and 8 vmapped runs) against the host
loop (Gymnasium's MuJoCo environment in C), each training and under a random policy (the
environment step's own cost under the same loop).

Usage:
    python experiments/bench/mjx_speed.py [--env-ids ID ...] [--steps N] [--out FILE.json]

Every device variant is compiled by a first call that takes the runs past
``learning_starts``; the second call of ``--steps`` steps is timed (compile times are
reported apart). The host loop's training rate is ``loop.train``'s (after its first,
compiling step); its random policy steps Gymnasium's environment with
``action_space.sample()``, resetting at an episode's end. Default config but
``learning_starts`` (100) and evaluations (off).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp

from ddpg_jax.config import Config
from ddpg_jax.envs import make_jax_env
from ddpg_jax.loop import train as host_train
from ddpg_jax.ondevice import make_runner, seed_keys

ROOT = Path(__file__).resolve().parents[2]
ENV_IDS = ("InvertedDoublePendulum-v5", "HalfCheetah-v5")
ROWS = ("host_random", "host_train_1", "device_random_1", "device_random_8", "device_train_1",
        "device_train_8")


def _timed(fn, *args):
    start = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - start


def device_random(env_id: str, runs: int, steps: int) -> dict:
    """The environment alone under ``lax.scan`` and ``vmap``: uniform random actions,
    reset where an episode ends."""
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
    _, run_s = _timed(fn, seed_keys(range(100, 100 + runs)))
    return {"env_steps_per_s": runs * steps / run_s, "first_call_s": compile_s}


def device_train(config: Config, runs: int, steps: int) -> dict:
    """``runner.advance`` of ``runs`` vmapped runs, past ``learning_starts`` first."""
    runner = make_runner(config)
    carry = jax.jit(jax.vmap(runner.init, in_axes=(0, None)))(seed_keys(range(runs)), None)
    fn = jax.jit(jax.vmap(lambda c: runner.advance(c, steps)[0]), donate_argnums=0)
    carry, compile_s = _timed(fn, carry)
    _, run_s = _timed(fn, carry)
    return {"env_steps_per_s": runs * steps / run_s, "first_call_s": compile_s}


def host_random(env_id: str, steps: int) -> dict:
    env = gym.make(env_id)
    env.reset(seed=0)
    env.action_space.seed(0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return {"env_steps_per_s": steps / (time.perf_counter() - start)}


def host_training(config: Config) -> dict:
    with tempfile.TemporaryDirectory() as run_dir:
        rate = host_train(config, Path(run_dir) / "run", quiet=True, progress=False)["steps_per_second"]
    return {"env_steps_per_s": rate}


def time_row(name: str, env_id: str, steps: int) -> dict:
    """One of ``ROWS`` for ``env_id``: ``{"env_steps_per_s", ...}``."""
    config = Config(env_id=env_id, learning_starts=100, warmup_steps=100, eval_every=0)
    if name == "host_random":
        return host_random(env_id, 2000)
    if name == "host_train_1":
        return host_training(config.replace(total_steps=100 + 4 * steps))
    kind, runs = name.rsplit("_", 1)
    if kind == "device_random":
        return device_random(env_id, int(runs), steps)
    return device_train(config, int(runs), steps)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-ids", nargs="+", default=list(ENV_IDS))
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--rows", nargs="+", default=list(ROWS), choices=ROWS,
                        help="the variants to time (default: all)")
    parser.add_argument("--out", type=Path, default=ROOT / "experiments/bench/results/mjx_speed.json")
    args = parser.parse_args()
    results = {"machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
               "backend": jax.default_backend(), "steps": args.steps, "envs": {}}
    for env_id in args.env_ids:
        row = results["envs"][env_id] = {}
        for name in args.rows:
            row[name] = time_row(name, env_id, args.steps)
            print(env_id, name, json.dumps(row[name]), flush=True)
            args.out.write_text(json.dumps(results, indent=1))

if __name__ == "__main__":
    main()
