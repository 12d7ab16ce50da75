"""Learning speed on Pendulum-v1 across seeds, with the acceptance figures of the core issue.

Usage:
    python experiments/learning/pendulum_seeds.py [--seeds 0 1 2 3 4] [--name defaults]
        [-- extra `ddpg-jax train` flags, e.g. --warmup-steps 1000]

Trains one run per seed (defaults: 20 000 env steps, deterministic evaluation of 10
fixed-start episodes every 1 000 steps), then writes into experiments/learning/NAME/:
``summary.json`` (per seed: steps to first reach -200 and -150, the last step below -200
after 8 000, final return; and their medians), ``table.md`` and ``curves.png`` (median
evaluation return with the interquartile band). Run directories go to
experiments/learning/runs/NAME/ (not committed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.loop import train
from ddpg_jax.runlog import read_metrics
from ddpg_jax.stats import first_step_at_or_above, iqm, quantile_band

HERE = Path(__file__).parent


def seed_summary(run_dir: Path) -> dict:
    evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
    steps = [r["step"] for r in evals]
    returns = [r["mean_return"] for r in evals]
    dips = [s for s, r in zip(steps, returns) if s > 8000 and r < -200]
    return {
        "steps_to_-200": first_step_at_or_above(steps, returns, -200.0),
        "steps_to_-150": first_step_at_or_above(steps, returns, -150.0),
        "dips_below_-200_after_8000": len(dips),
        "final_return": returns[-1],
        "eval_steps": steps,
        "eval_returns": returns,
    }


def _median(values):
    vals = [np.inf if v is None else v for v in values]
    m = float(np.median(vals))
    return None if not np.isfinite(m) else m


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--name", default="defaults")
    parser.add_argument("--total-steps", type=int, default=20_000)
    parser.add_argument("overrides", nargs="*", help="config fields as key=value (TOML values)")
    args = parser.parse_args()
    import tomllib

    overrides = tomllib.loads("\n".join(args.overrides)) if args.overrides else {}
    out_dir = HERE / args.name
    out_dir.mkdir(parents=True, exist_ok=True)
    per_seed = {}
    for seed in args.seeds:
        config = Config.from_dict({**Config().to_dict(), "total_steps": args.total_steps,
                                   "seed": seed, **overrides})
        run_dir = HERE / "runs" / args.name / f"seed{seed}"
        t0 = time.perf_counter()
        result = train(config, run_dir, overwrite=True, quiet=True, progress=False)
        per_seed[seed] = seed_summary(run_dir)
        per_seed[seed]["steps_per_second"] = result["steps_per_second"]
        s = per_seed[seed]
        print(f"seed {seed}: -200 at {s['steps_to_-200']}, -150 at {s['steps_to_-150']}, "
              f"final {s['final_return']:.1f}, dips {s['dips_below_-200_after_8000']} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)

    finals = [s["final_return"] for s in per_seed.values()]
    medians = {
        "steps_to_-200": _median([s["steps_to_-200"] for s in per_seed.values()]),
        "steps_to_-150": _median([s["steps_to_-150"] for s in per_seed.values()]),
        "final_return": float(np.median(finals)),
        "final_return_iqm": iqm(finals),
        "runs_with_dips_after_8000": sum(s["dips_below_-200_after_8000"] > 0 for s in per_seed.values()),
    }
    curves = np.array([s["eval_returns"] for s in per_seed.values()])
    med_curve = np.median(curves, axis=0)
    steps = next(iter(per_seed.values()))["eval_steps"]
    medians["median_curve_dips_below_-200_after_8000"] = int(
        sum(1 for s, r in zip(steps, med_curve) if s > 8000 and r < -200))
    summary = {"name": args.name, "overrides": overrides, "config": Config.from_dict(
        {**Config().to_dict(), **overrides}).to_dict(), "command": "python " + " ".join(sys.argv),
        "per_seed": per_seed, "medians": medians}
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")

    lines = ["| seed | steps to -200 | steps to -150 | final return | evals < -200 after 8k |",
             "|---:|---:|---:|---:|---:|"]
    for seed, s in per_seed.items():
        lines.append(f"| {seed} | {s['steps_to_-200']} | {s['steps_to_-150']} | "
                     f"{s['final_return']:.1f} | {s['dips_below_-200_after_8000']} |")
    lines.append(f"| **median** | **{medians['steps_to_-200']:.0f}** | "
                 f"**{medians['steps_to_-150']:.0f}** | **{medians['final_return']:.1f}** | "
                 f"{medians['runs_with_dips_after_8000']} runs |")
    (out_dir / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    med, lo, hi = quantile_band(curves)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for c in curves:
        ax.plot(steps, c, color="C0", alpha=0.25, lw=0.8)
    ax.plot(steps, med, color="C0", lw=2, label=f"median of {len(curves)} seeds")
    ax.fill_between(steps, lo, hi, color="C0", alpha=0.2, label="interquartile range")
    for level in (-200, -150):
        ax.axhline(level, color="gray", ls="--", lw=0.8)
    ax.set(xlabel="environment steps", ylabel="evaluation return (10 fixed starts)",
           title=f"DDPG on Pendulum-v1 ({args.name})", ylim=(-1700, 0))
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(out_dir / "curves.png", dpi=110)
    print(f"wrote {out_dir}")


if __name__ == "__main__":
    main()
