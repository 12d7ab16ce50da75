"""The on-device loop with 1 against 2 host devices (``XLA_FLAGS=
--xla_force_host_platform_device_count=N``), at 2, 8 and 32 runs, in interleaved rounds.

Usage:
    python experiments/bench/host_devices.py [--rounds 3] [--steps 600] [--max-runs N]
        [--out FILE.json]

Each measurement is a fresh process (the device count is fixed when jax is imported)
that trains one batch of Pendulum-v1 runs (seeds 0..R-1, the default config but
``total_steps``, ``learning_starts`` 100, no intermediate evaluations or checkpoints,
one final Gymnasium episode) with ``ddpg_jax.ondevice.driver.train_runs``, as
``ddpg-jax train --on-device --seeds`` does. It reports the aggregate env steps/s of the
batch's compiled segments (``timing.json``: compile apart) and the process's wall clock.
Each round runs every (runs, devices) pair once, the order of the device counts
alternating between rounds (one compilation cache for all, so later rounds load what the
first compiled); the machine's load average is recorded beside them; the table gives medians over rounds and the ratio of the
medians (2 devices over 1). ``--max-runs`` is passed to ``train_runs`` (its chunking);
the default sends each batch whole.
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
RUNS = (2, 8, 32)
DEVICES = (1, 2)

_WORKER = """
import json, sys, inspect
from pathlib import Path
import jax
from ddpg_jax import compile_cache
from ddpg_jax.config import Config
from ddpg_jax.ondevice.batch import combinations
from ddpg_jax.ondevice.driver import train_runs
runs, steps, devices, max_runs, root = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5]
compile_cache.enable(sys.argv[6])
assert len(jax.devices()) == devices, jax.devices()
base = Config(total_steps=steps, learning_starts=100, eval_every=0, checkpoint_every=0,
              log_every=100, eval_episodes=1)
configs, names = combinations(base, list(range(runs)), {})
kwargs = {"max_runs": max_runs or runs} if "max_runs" in inspect.signature(train_runs).parameters else {}
train_runs(configs, root, names, quiet=True, progress=False, manifest=False, **kwargs)
timing = json.loads((Path(root) / names[0] / "timing.json").read_text())
print(json.dumps(timing))
"""


def measure(runs: int, devices: int, steps: int, max_runs: int, cache: str) -> dict:
    """One fresh process training ``runs`` runs with ``devices`` host devices, with the
    compilation cache ``cache`` (the first round fills it)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}"}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", _WORKER, str(runs), str(steps), str(devices),
                              str(max_runs), tmp, cache], env=env, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    timing = json.loads(out.stdout.strip().splitlines()[-1])
    return {"segment_sps": timing["aggregate_steps_per_second"], "wall_s": wall,
            "compile_s": timing["compile_seconds"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=600, help="total_steps of each run")
    parser.add_argument("--max-runs", type=int, default=0, help="train_runs' chunk size (0: whole batches)")
    parser.add_argument("--out", type=Path, default=ROOT / "experiments/bench/results/host_devices.json")
    args = parser.parse_args()
    found: dict[str, list[dict]] = {f"{r}x{d}": [] for r in RUNS for d in DEVICES}
    cache = tempfile.mkdtemp(prefix="host-devices-xla-")
    load = [os.getloadavg()[0]]
    for k in range(args.rounds):
        order = DEVICES if k % 2 == 0 else DEVICES[::-1]
        for runs in RUNS:
            for devices in order:
                m = measure(runs, devices, args.steps, args.max_runs, cache)
                load.append(os.getloadavg()[0])
                found[f"{runs}x{devices}"].append(m)
                print(f"round {k}: {runs:>2} runs, {devices} host devices: {m['segment_sps']:6.0f} env "
                      f"steps/s, wall {m['wall_s']:5.1f} s", file=sys.stderr, flush=True)
    table = []
    for runs in RUNS:
        med = {d: {key: statistics.median(m[key] for m in found[f"{runs}x{d}"])
                   for key in ("segment_sps", "wall_s", "compile_s")} for d in DEVICES}
        table.append({"runs": runs, **{f"sps_{d}": med[d]["segment_sps"] for d in DEVICES},
                      **{f"wall_{d}": med[d]["wall_s"] for d in DEVICES},
                      **{f"compile_{d}": med[d]["compile_s"] for d in DEVICES},
                      "ratio_sps": med[2]["segment_sps"] / med[1]["segment_sps"],
                      "ratio_wall": med[1]["wall_s"] / med[2]["wall_s"]})
    print("| runs | env steps/s, 1 device | 2 devices | ratio | wall s, 1 device | 2 devices | ratio |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for row in table:
        print(f"| {row['runs']} | {row['sps_1']:.0f} | {row['sps_2']:.0f} | {row['ratio_sps']:.2f}x | "
              f"{row['wall_1']:.1f} | {row['wall_2']:.1f} | {row['ratio_wall']:.2f}x |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": "python experiments/bench/host_devices.py " + " ".join(sys.argv[1:]),
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count()},
        "steps": args.steps, "rounds": args.rounds, "max_runs": args.max_runs,
        "load_average_1min": load,
        "table": table, "measurements": found}, indent=2) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
