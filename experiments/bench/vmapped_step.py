"""The vmapped train step of the batched loops with its learning flag shared over the runs
axis (``jax.vmap(ts.step, axis_name=RUNS_AXIS)``, what the loops compile) against the flag
per run (``jax.vmap(ts.step)``, what they compiled before), in interleaved rounds.

Usage:
    python experiments/bench/vmapped_step.py [--config experiments/envs/bipedal_td3.toml]
        [--runs 1,2] [--buffers 100000,1000000] [--steps 40] [--rounds 3] [--out FILE.json]

Per run the flag is batched, so ``vmap`` turns the update's ``lax.cond`` into a select of
both branches (a warm-up step pays for an update) and, for some shapes, XLA fuses the
replay write into the batch's gather and copies whole replay fields each step. Each case
(runs R, buffer size B, phase ``warm-up`` or ``learning``, variant) compiles the step for
the config's sizes (BipedalWalker-v3: 24 observations, 4 actions) with the buffer's
capacity B, then times ``--steps`` calls after 3 untimed ones, blocking on each call's
action as the host vector loop does. ``warm-up``: ``learning_starts`` above the buffer's
fill, so the update is skipped; ``learning``: ``learning_starts`` 1. A round runs every
case once, the variants' order alternating between rounds; the table gives the median
ms per step over rounds, env steps/s of the R runs, the ratio (shared over per run), and
the number of replay-field copies in each compiled step.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.train_step import RUNS_AXIS, EnvTransition, train_step_for

HERE = Path(__file__).resolve().parent
VARIANTS = ("shared", "per_run")  # the learning flag over the runs axis, or per run
OBS_DIM, ACT_DIM = 24, 4


def build(config: Config, runs: int, buffer: int, learning: bool, variant: str):
    """The compiled step, its first state and inputs, and its count of replay-field copies."""
    cfg = config.replace(buffer_size=buffer, learning_starts=1 if learning else buffer,
                         warmup_steps=0 if learning else config.warmup_steps)
    ts = train_step_for(cfg, OBS_DIM, ACT_DIM)
    states = jax.jit(jax.vmap(ts.init))(jnp.stack([jax.random.PRNGKey(i) for i in range(runs)]))
    z = lambda *shape: np.zeros((runs, *shape), np.float32)  # noqa: E731
    transition = EnvTransition(z(OBS_DIM), z(ACT_DIM), z(), z(OBS_DIM), z(), z())
    axis = RUNS_AXIS if variant == "shared" else None
    step = jax.jit(jax.vmap(ts.step, axis_name=axis), donate_argnums=0)
    compiled = step.lower(states, transition, z(OBS_DIM)).compile()
    copies = sum(1 for line in compiled.as_text().splitlines()
                 if "copy(" in line and f",{buffer}" in line.split("copy(")[0])
    return compiled, states, transition, z(OBS_DIM), copies


def time_case(config: Config, runs: int, buffer: int, learning: bool, variant: str, steps: int):
    compiled, states, transition, obs, copies = build(config, runs, buffer, learning, variant)
    for _ in range(3):
        states, action, _ = compiled(states, transition, obs)
        np.asarray(action)
    t0 = time.perf_counter()
    for _ in range(steps):
        states, action, _ = compiled(states, transition, obs)
        np.asarray(action)
    return (time.perf_counter() - t0) / steps * 1e3, copies


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(HERE.parent / "envs" / "bipedal_td3.toml"))
    p.add_argument("--runs", default="1,2")
    p.add_argument("--buffers", default="100000,1000000")
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", default=str(HERE / "results" / "vmapped_step.json"))
    args = p.parse_args(argv)
    config = Config.from_file(args.config)
    runs_list = [int(r) for r in args.runs.split(",")]
    buffers = [int(b) for b in args.buffers.split(",")]
    cases = [(r, b, ph) for r in runs_list for b in buffers for ph in ("warm-up", "learning")]
    times: dict[tuple, list[float]] = {}
    copies: dict[tuple, int] = {}
    loads = []
    for rnd in range(args.rounds):
        order = VARIANTS if rnd % 2 == 0 else VARIANTS[::-1]
        for r, b, ph in cases:
            for v in order:
                ms, n = time_case(config, r, b, ph == "learning", v, args.steps)
                times.setdefault((r, b, ph, v), []).append(ms)
                copies[(r, b, ph, v)] = n
                print(f"round {rnd + 1}: {r} runs, buffer {b}, {ph}, {v}: {ms:.2f} ms/step, "
                      f"{n} replay-field copies", flush=True)
        loads.append(os.getloadavg()[0])
    rows = []
    for r, b, ph in cases:
        med = {v: statistics.median(times[(r, b, ph, v)]) for v in VARIANTS}
        rows.append({"runs": r, "buffer_size": b, "phase": ph,
                     **{f"{v}_ms": med[v] for v in VARIANTS},
                     **{f"{v}_env_steps_per_s": r * 1e3 / med[v] for v in VARIANTS},
                     "ratio": med["per_run"] / med["shared"],
                     **{f"{v}_copies": copies[(r, b, ph, v)] for v in VARIANTS}})
    lines = ["| runs | buffer | phase | per run: ms/step | copies | shared: ms/step | copies | "
             "env steps/s, per run | shared | ratio |",
             "| ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for x in rows:
        lines.append(f"| {x['runs']} | {x['buffer_size']:,} | {x['phase']} | {x['per_run_ms']:.2f} | "
                     f"{x['per_run_copies']} | {x['shared_ms']:.2f} | {x['shared_copies']} | "
                     f"{x['per_run_env_steps_per_s']:.0f} | {x['shared_env_steps_per_s']:.0f} | "
                     f"{x['ratio']:.1f}x |")
    print("\n".join(lines))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"config": args.config, "steps": args.steps, "rounds": args.rounds,
                               "machine": platform.processor() or platform.machine(),
                               "cpus": os.cpu_count(), "load_average_after_each_round": loads,
                               "jax": jax.__version__, "rows": rows}, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
