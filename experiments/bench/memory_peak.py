"""Peak resident memory of ``ddpg-jax train --on-device`` at the default config, for a few
numbers of runs, against the estimate the memory check refuses by
(``resources.memory_estimate``, as ``ondevice.batch.check_memory`` takes it).

Usage:
    python experiments/bench/memory_peak.py [--runs 1 8 64] [--total-steps 1500] [--out FILE.json]

Each count of runs trains in a fresh process (seeds 0..N-1, ``--eval-every 500``), which
reports its own peak resident set size (``VmHWM`` in ``/proc/self/status``) when the
command has returned: everything the run held at any moment, the process's own imports
and compiled code included. The compilation cache (``DDPG_JAX_CACHE_DIR``) matters: where
it holds the shapes, XLA's compiler never runs and the peak is lower.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Runs the CLI in this process, then prints its peak RSS in bytes: VmHWM of
# /proc/self/status (KiB), the high-water mark of this program's own memory. (getrusage's
# ru_maxrss is kept across execve on Linux, so it would report the parent's size where a
# large process, a test runner say, started this one.)
PEAK = ("import json, sys\n"
        "from ddpg_jax.cli import main\n"
        "code = main(sys.argv[1:])\n"
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')][0].split()[1]\n"
        "print(json.dumps({'code': code, 'peak': int(hwm) * 1024}))\n")


def peak_rss(runs: int, total_steps: int, run_dir: Path, extra: list[str] = ()) -> int:
    """Peak RSS in bytes of one ``train --on-device`` process of ``runs`` runs."""
    args = ["train", "--on-device", "--seeds", f"0-{runs - 1}", "--total-steps", str(total_steps),
            "--eval-every", "500", "--run-dir", str(run_dir), "--no-progress", "--overwrite", *extra]
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", PEAK, *args], env=env, check=True,
                         capture_output=True, text=True).stdout
    result = json.loads(out.strip().splitlines()[-1])
    if result["code"] != 0:
        raise SystemExit(f"train exited {result['code']}")
    return result["peak"]


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from ddpg_jax.config import Config
    from ddpg_jax.resources import memory_estimate

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, nargs="+", default=[1, 8, 64])
    parser.add_argument("--total-steps", type=int, default=1500)
    parser.add_argument("--out", type=Path, default=ROOT / "experiments/bench/results/memory_peak.json")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.runs:
            peak = peak_rss(n, args.total_steps, Path(tmp) / f"runs{n}")
            estimate = memory_estimate(Config(), 3, 1, n, on_device=True)
            rows.append({"runs": n, "peak_rss": peak, "estimate": estimate})
            print(f"{n:>3d} runs: peak RSS {peak / 2**30:.3f} GiB, estimate {estimate / 2**30:.3f} GiB",
                  flush=True)
    print("\n| runs | peak RSS, GiB | estimate, GiB |")
    print("| ---: | ---: | ---: |")
    for r in rows:
        print(f"| {r['runs']} | {r['peak_rss'] / 2**30:.2f} | {r['estimate'] / 2**30:.2f} |")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({
        "command": f"ddpg-jax train --on-device --seeds 0-(N-1) --total-steps {args.total_steps} "
                   "--eval-every 500", "rows": rows,
        "machine": platform.processor() or platform.machine(), "cores": os.cpu_count(),
    }, indent=2) + "\n")


if __name__ == "__main__":
    main()
