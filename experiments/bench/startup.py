"""Start-up time of ``ddpg-jax train --total-steps 200``, this checkout against another,
in interleaved rounds.

Usage:
    python experiments/bench/startup.py --baseline DIR [--rounds 5] [--out FILE.json]

``DIR`` is another checkout of the package (e.g. ``git worktree add /tmp/before COMMIT``).
Each round runs, for each checkout in turn, the command twice with a compilation cache of
that checkout's own (so neither loads the other's executables): the first run fills the
cache, the second is the one a user waits for on every later run, and is what the table
reports (wall clock of the whole process, as ``time`` gives it). The order of the two
checkouts alternates between rounds. The table gives medians and ranges, and the ratio
of the medians (this checkout over the baseline: below 1 is faster).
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
COMMAND = ["-m", "ddpg_jax.cli", "train", "--total-steps", "200", "--no-progress", "--overwrite"]


def timed_run(code: Path, run_dir: Path, cache: Path) -> float:
    """Wall-clock seconds of one ``train --total-steps 200`` process of checkout ``code``."""
    env = {**os.environ, "PYTHONPATH": str(code), "DDPG_JAX_CACHE_DIR": str(cache),
           "JAX_PLATFORMS": "cpu"}
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *COMMAND, "--run-dir", str(run_dir)], env=env, check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=run_dir.parent)
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--baseline", type=Path, required=True, help="another checkout of the package")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=ROOT / "experiments/bench/results/startup.json")
    args = parser.parse_args()
    if not (args.baseline / "ddpg_jax").is_dir():
        parser.error(f"--baseline {str(args.baseline)!r} holds no ddpg_jax package")
    codes = {"this": ROOT, "baseline": args.baseline.resolve()}
    seconds: dict[str, dict[str, list[float]]] = {k: {"first": [], "second": []} for k in codes}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            order = list(codes) if r % 2 == 0 else list(codes)[::-1]
            for name in order:
                cache = Path(tmp) / f"cache-{name}-{r}"
                for which in ("first", "second"):
                    run_dir = Path(tmp) / f"run-{name}"
                    seconds[name][which].append(timed_run(codes[name], run_dir, cache))
            print(f"round {r + 1}: " + ", ".join(
                f"{n} {seconds[n]['second'][-1]:.2f} s" for n in codes), flush=True)
    med = {n: {w: statistics.median(v) for w, v in s.items()} for n, s in seconds.items()}
    ratio = med["this"]["second"] / med["baseline"]["second"]
    print("\n| checkout | first run, s (median, range) | second run, s (median, range) |")
    print("| --- | ---: | ---: |")
    for n in codes:
        cells = [f"{med[n][w]:.2f} ({min(seconds[n][w]):.2f}-{max(seconds[n][w]):.2f})"
                 for w in ("first", "second")]
        print(f"| {n} | {cells[0]} | {cells[1]} |")
    print(f"\nsecond run, this / baseline: {ratio:.3f}x over {args.rounds} interleaved rounds")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": "ddpg-jax " + " ".join(COMMAND[2:]), "rounds": args.rounds,
        "baseline": str(args.baseline), "seconds": seconds, "median": med,
        "second_run_ratio": ratio, "machine": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
    }, indent=2) + "\n")


if __name__ == "__main__":
    main()
