"""The host vector loop against separate processes: N seeds of one Gymnasium environment
in one ``ddpg-jax train --seeds`` process (``--vector sync`` and/or ``async``) against the
same N seeds as separate ``ddpg-jax train --seed S`` processes, two at a time (what a user
of two cores does without it), in interleaved rounds.

Usage:
    python experiments/bench/host_vector.py [--env-id Pendulum-v1] [--seeds 8]
        [--total-steps 3000] [--rounds 2] [--vector sync,async] [--eval-episodes 10]
        [--out FILE.json]

Each round runs every variant once, in turn. A variant's figure is its aggregate env
steps/s, N x total_steps over the wall-clock time of its processes from start to exit
(start-up, compiling and the final evaluations included: what a user waits for), and,
beside it, the training loops' own rate (``timing.json``: after the first, compiling
step, evaluations excluded; for the separate processes, the two concurrent runs' rates
summed). The table gives medians over rounds and each variant's ratio to the separate
processes. Evaluations during training are off (``--eval-every 0``); every other field is
the default config's. JAX's persistent compilation cache is on, as for a user: from the
second round on, both sides load their compiled steps. A third figure, env steps per CPU
second of the processes (user + system, ``getrusage`` of the finished children; an async
variant's workers are counted where their parent reaped them), is what a machine shared
with other work shows best: there the scheduler gives each process a share, so two
processes get twice one's.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "experiments" / "bench" / "results"


EVAL_EPISODES = 10  # the final evaluation's episodes (the default config's)
_FINAL_EVAL = [EVAL_EPISODES]  # as --eval-episodes sets it


def _train(extra: list[str], run_dir: Path, total_steps: int, env_id: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "ddpg_jax.cli", "train", "--env-id", env_id, "--total-steps",
           str(total_steps), "--eval-every", "0", "--eval-episodes", str(_FINAL_EVAL[0]),
           "--no-progress", "--run-dir", str(run_dir), *extra]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait(proc: subprocess.Popen) -> None:
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"a training process failed ({proc.returncode}): {err.strip()[-500:]}")


def _cpu_seconds() -> float:
    """User and system CPU seconds of this process's finished children so far."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _rate(run_dir: Path, key: str) -> float:
    return float(json.loads((run_dir / "timing.json").read_text())[key])


def vector_variant(mode: str, seeds: int, total_steps: int, env_id: str, tmp: Path) -> dict:
    root = tmp / f"vector-{mode}"
    t0, cpu0 = time.perf_counter(), _cpu_seconds()
    _wait(_train(["--seeds", f"0-{seeds - 1}", "--vector", mode], root, total_steps, env_id))
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    return {"wall_seconds": wall, "aggregate": seeds * total_steps / wall,
            "steps_per_cpu_second": seeds * total_steps / cpu,
            "loop_aggregate": _rate(root / "seed0", "aggregate_steps_per_second")}


def separate_variant(seeds: int, total_steps: int, env_id: str, tmp: Path) -> dict:
    """The seeds as separate processes, two at a time."""
    t0, cpu0, loop_rates = time.perf_counter(), _cpu_seconds(), []
    for first in range(0, seeds, 2):
        pair = list(range(first, min(first + 2, seeds)))
        procs = [_train(["--seed", str(s)], tmp / f"single-{s}", total_steps, env_id) for s in pair]
        for proc in procs:
            _wait(proc)
        loop_rates.append(sum(_rate(tmp / f"single-{s}", "steps_per_second") for s in pair))
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    return {"wall_seconds": wall, "aggregate": seeds * total_steps / wall,
            "steps_per_cpu_second": seeds * total_steps / cpu,
            "loop_aggregate": statistics.median(loop_rates)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-id", default="Pendulum-v1")
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--total-steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--vector", default="sync", help="comma list of sync, async")
    parser.add_argument("--eval-episodes", type=int, default=EVAL_EPISODES,
                        help="the final evaluation's episodes, on both sides")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    _FINAL_EVAL[0] = args.eval_episodes
    modes = args.vector.split(",")
    rounds: list[dict] = []
    for r in range(args.rounds):
        with tempfile.TemporaryDirectory() as tmp:
            row = {f"vector_{m}": vector_variant(m, args.seeds, args.total_steps, args.env_id, Path(tmp))
                   for m in modes}
            row["separate_2_at_a_time"] = separate_variant(args.seeds, args.total_steps, args.env_id, Path(tmp))
        rounds.append(row)
        print(f"round {r + 1}: " + ", ".join(f"{k} {v['aggregate']:.0f}" for k, v in row.items()), flush=True)
    names = list(rounds[0])
    median = {n: {k: statistics.median(rd[n][k] for rd in rounds) for k in rounds[0][n]} for n in names}
    base = median["separate_2_at_a_time"]
    print(f"\n{args.env_id}, {args.seeds} seeds x {args.total_steps} steps, medians of {args.rounds} rounds")
    print("| variant | wall s | env steps/s, end to end | ratio | loop env steps/s | ratio "
          "| env steps per CPU s | ratio |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in names:
        m = median[n]
        print(f"| {n} | {m['wall_seconds']:.0f} | {m['aggregate']:.0f} | {m['aggregate'] / base['aggregate']:.2f}x "
              f"| {m['loop_aggregate']:.0f} | {m['loop_aggregate'] / base['loop_aggregate']:.2f}x "
              f"| {m['steps_per_cpu_second']:.0f} | {m['steps_per_cpu_second'] / base['steps_per_cpu_second']:.2f}x |")
    result = {"command": "python experiments/bench/host_vector.py " + " ".join(sys.argv[1:]),
              "env_id": args.env_id, "seeds": args.seeds, "total_steps": args.total_steps,
              "eval_episodes": args.eval_episodes,
              "rounds": rounds, "median": median, "machine": platform.processor() or platform.machine(),
              "cpus": os.cpu_count(), "load_average_at_end": os.getloadavg()}
    out = args.out or RESULTS / f"host_vector_{args.env_id}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
