"""The tuned preset over seeds 0-9 in the host loop (real Gymnasium), two runs at a time.

Usage:
    python experiments/final_return/preset.py [--preset experiments/final_return/pendulum_tuned.toml]

Each run is ``ddpg-jax train --config PRESET --seed S`` in its own process (the command
the README gives), into experiments/final_return/runs/STEM_host/preset-seedS, STEM the
preset file's name; a run whose eval.json exists is kept. ``analyze.py`` then reports
them as the row STEM (``pendulum_tuned``; ``tutorial_defaults`` for the defaults).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", type=Path, default=HERE / "pendulum_tuned.toml")
    parser.add_argument("--seeds", type=int, nargs="*", default=list(range(10)))
    parser.add_argument("--parallel", type=int, default=2)
    parser.add_argument("--name", default=None,
                        help="the row's name (default: the preset file's stem), e.g. for other seeds")
    args = parser.parse_args()
    root = HERE / "runs" / f"{args.name or args.preset.stem}_host"
    todo = [s for s in args.seeds if not (root / f"preset-seed{s}" / "eval.json").exists()]
    running: list[tuple[int, subprocess.Popen]] = []
    t0 = time.perf_counter()
    for seed in todo:
        while len(running) >= args.parallel:
            done = running.pop(0)
            print(f"seed {done[0]}: exit {done[1].wait()}", flush=True)
        running.append((seed, subprocess.Popen(
            [sys.executable, "-m", "ddpg_jax.cli", "train", "--config", str(args.preset), "--seed",
             str(seed), "--run-dir", str(root / f"preset-seed{seed}"), "--overwrite", "--no-progress"],
            stdout=subprocess.DEVNULL)))
    for seed, proc in running:
        print(f"seed {seed}: exit {proc.wait()}", flush=True)
    print(f"{len(todo)} runs in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
