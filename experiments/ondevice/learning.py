"""The same learning on the device as in the host loop: seeds 0-7, 20 000 steps, defaults.

Usage:
    python experiments/ondevice/learning.py [--seeds 0-7] [--total-steps 20000] [--no-host]

Trains the seeds as one batch on the device (``ondevice.driver.train_runs``, run
directories in experiments/ondevice/runs/, not committed), then compares with the host
loop (``loop.train``) on the same seeds: the host figures are read from
experiments/learning/defaults/summary.json where that holds the seed, and trained here
otherwise (``--no-host`` skips those). Per seed: the final return of the final policy
evaluated in real Gymnasium (10 fixed starts, ``eval.json``), and the steps to first reach
-200 on the evaluation curve (every 1 000 steps; on the device the JAX Pendulum on the same
fixed starts). Writes summary.json and table.md here. Goals: median final return >= -125,
median steps to -200 within 1 000 of the host loop's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.ondevice.batch import combinations
from ddpg_jax.ondevice.driver import train_runs
from ddpg_jax.runlog import read_metrics
from ddpg_jax.seed_ranges import parse_seeds
from ddpg_jax.stats import first_step_at_or_above

HERE = Path(__file__).parent
HOST_SUMMARY = HERE.parent / "learning" / "defaults" / "summary.json"


def curve(run_dir: Path) -> tuple[list[int], list[float]]:
    evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
    return [r["step"] for r in evals], [r["mean_return"] for r in evals]


def host_seeds(seeds: list[int], total_steps: int, train_missing: bool) -> dict[int, dict]:
    """Per seed: the host loop's steps to -200 and final return (Gymnasium)."""
    known = {}
    if HOST_SUMMARY.exists():
        summary = json.loads(HOST_SUMMARY.read_text())
        if summary["config"]["total_steps"] == total_steps:
            known = {int(s): v for s, v in summary["per_seed"].items()}
    cache = HERE / "host_seeds.json"
    if cache.exists():
        known.update({int(s): v for s, v in json.loads(cache.read_text()).items()
                      if v.get("total_steps", total_steps) == total_steps})
    if train_missing:
        from ddpg_jax.loop import train

        for seed in seeds:
            if seed in known:
                continue
            run_dir = HERE / "runs" / "host" / f"seed{seed}"
            result = train(Config(seed=seed, total_steps=total_steps), run_dir, overwrite=True,
                           quiet=True, progress=False)
            steps, returns = curve(run_dir)
            known[seed] = {"steps_to_-200": first_step_at_or_above(steps, returns, -200.0),
                           "final_return": result["mean_return"], "total_steps": total_steps,
                           "steps_per_second": result["steps_per_second"]}
            cached = json.loads(cache.read_text()) if cache.exists() else {}
            cached[str(seed)] = known[seed]
            cache.write_text(json.dumps(cached, indent=2) + "\n")
            print(f"host seed {seed}: -200 at {known[seed]['steps_to_-200']}, final "
                  f"{known[seed]['final_return']:.1f}", flush=True)
    return {s: known[s] for s in seeds if s in known}


def _median(values):
    vals = [np.inf if v is None else v for v in values]
    m = float(np.median(vals)) if vals else float("nan")
    return m if np.isfinite(m) else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-7")
    parser.add_argument("--total-steps", type=int, default=20_000)
    parser.add_argument("--no-host", action="store_true", help="do not train missing host-loop seeds")
    args = parser.parse_args()
    seeds = parse_seeds(args.seeds)
    base = Config(total_steps=args.total_steps)
    configs, names = combinations(base, seeds, {})
    t0 = time.perf_counter()
    results = train_runs(configs, HERE / "runs" / "device", names, overwrite=True, quiet=True,
                         progress=False)
    device_seconds = time.perf_counter() - t0
    device = {}
    for seed, result in zip(seeds, results, strict=True):
        steps, returns = curve(Path(result["run_dir"]))
        device[seed] = {"steps_to_-200": first_step_at_or_above(steps, returns, -200.0),
                        "final_return": result["mean_return"],
                        "final_device_return": result["device_mean_return"],
                        "eval_steps": steps, "eval_returns": returns}
    host = host_seeds(seeds, args.total_steps, not args.no_host)
    medians = {
        "device_final_return": _median([d["final_return"] for d in device.values()]),
        "device_steps_to_-200": _median([d["steps_to_-200"] for d in device.values()]),
        "host_final_return": _median([h["final_return"] for h in host.values()]),
        "host_steps_to_-200": _median([h["steps_to_-200"] for h in host.values()]),
    }
    goals = {"device_median_final_return_>=_-125": medians["device_final_return"] >= -125}
    if medians["host_steps_to_-200"] is not None and medians["device_steps_to_-200"] is not None:
        goals["steps_to_-200_within_1000_of_host"] = bool(
            abs(medians["device_steps_to_-200"] - medians["host_steps_to_-200"]) <= 1000)
    summary = {
        "command": "python " + " ".join(sys.argv), "config": base.to_dict(), "seeds": seeds,
        "host_seeds": sorted(host), "device_seconds_incl_compile_and_gymnasium_eval": device_seconds,
        "device_aggregate_steps_per_second": results[0]["steps_per_second"] * len(results),
        "per_seed": {"device": device, "host": host}, "medians": medians, "goals": goals,
    }
    (HERE / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    lines = ["| seed | device: steps to -200 | device: final return | host: steps to -200 | host: final return |",
             "|---:|---:|---:|---:|---:|"]
    for seed in seeds:
        d, h = device[seed], host.get(seed, {})
        hf = h.get("final_return")
        lines.append(f"| {seed} | {d['steps_to_-200']} | {d['final_return']:.1f} | "
                     f"{h.get('steps_to_-200', 'n/a')} | {'n/a' if hf is None else format(hf, '.1f')} |")

    def fmt(v, spec):
        return "n/a" if v is None else format(v, spec)

    lines.append(f"| **median** | **{fmt(medians['device_steps_to_-200'], '.0f')}** | "
                 f"**{fmt(medians['device_final_return'], '.1f')}** | "
                 f"**{fmt(medians['host_steps_to_-200'], '.0f')}** | "
                 f"**{fmt(medians['host_final_return'], '.1f')}** |")
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(json.dumps(goals))


if __name__ == "__main__":
    main()
