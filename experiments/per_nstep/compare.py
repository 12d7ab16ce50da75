"""Uniform replay vs prioritized replay vs 3-step returns vs both, on Pendulum-v1.

Usage:
    python experiments/per_nstep/compare.py [--seeds 0 1 2 3 4] [--variants uniform per ...]
        [--total-steps 20000] [--reuse]

Trains every variant at every seed with ``ddpg_jax.loop.train`` (the default config
otherwise: 20 000 env steps, deterministic evaluation of 10 fixed-start episodes every
1 000 steps), seed by seed so that a cut-short run still compares like with like. Run
directories go to experiments/per_nstep/runs/VARIANT/seedS/ (not committed); ``--reuse``
keeps a finished run whose config matches. Then writes, next to this file:

- ``summary.json``: per run, steps to first reach -200 and -150, final and best
  return, the evaluation curve; per variant, their medians, the interquartile mean of
  the final returns and the acceptance checks (median steps to -200 <= 4 000, median
  final return >= -130);
- ``table.md``: the same as a table;
- ``curves.png``: per variant, the median evaluation return across seeds with the
  interquartile band (full range, and zoomed on the last 15 000 steps).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.loop import train
from ddpg_jax.runlog import read_metrics
from ddpg_jax.stats import first_step_at_or_above, iqm, quantile_band

HERE = Path(__file__).parent
VARIANTS = {
    "uniform": {},
    "per": {"buffer": "prioritized"},
    "nstep3": {"n_step": 3},
    "per+nstep3": {"buffer": "prioritized", "n_step": 3},
}
LABELS = {"uniform": "uniform, 1-step", "per": "prioritized, 1-step",
          "nstep3": "uniform, 3-step", "per+nstep3": "prioritized, 3-step"}
STEPS_TO_200_MAX = 4_000
FINAL_MIN = -130.0


def run_summary(run_dir: Path) -> dict:
    evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
    steps = [r["step"] for r in evals]
    returns = [r["mean_return"] for r in evals]
    return {
        "steps_to_-200": first_step_at_or_above(steps, returns, -200.0),
        "steps_to_-150": first_step_at_or_above(steps, returns, -150.0),
        "final_return": returns[-1],
        "best_return": max(returns),
        "eval_steps": steps,
        "eval_returns": returns,
    }


def finished(run_dir: Path, config: Config) -> bool:
    try:
        saved = json.loads((run_dir / "config.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return False
    return saved == config.to_dict() and (run_dir / "eval.json").exists()


def median_or_none(values) -> float | None:
    """Median, counting a run that never got there (None) as infinitely late."""
    m = float(np.median([np.inf if v is None else v for v in values]))
    return m if np.isfinite(m) else None


def variant_summary(runs: dict[int, dict]) -> dict:
    finals = [r["final_return"] for r in runs.values()]
    to200 = median_or_none([r["steps_to_-200"] for r in runs.values()])
    final = float(np.median(finals))
    return {
        "seeds": sorted(runs),
        "median_steps_to_-200": to200,
        "median_steps_to_-150": median_or_none([r["steps_to_-150"] for r in runs.values()]),
        "median_final_return": final,
        "iqm_final_return": iqm(finals),
        "median_best_return": float(np.median([r["best_return"] for r in runs.values()])),
        "passes_steps_to_-200": to200 is not None and to200 <= STEPS_TO_200_MAX,
        "passes_final_return": final >= FINAL_MIN,
    }


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.4))
    for i, (name, runs) in enumerate(results.items()):
        steps = np.asarray(next(iter(runs.values()))["eval_steps"])
        curves = np.array([r["eval_returns"] for r in runs.values()])
        med, lo, hi = quantile_band(curves)
        for ax in axes:
            ax.plot(steps, med, color=f"C{i}", lw=2, label=f"{LABELS.get(name, name)} ({len(curves)} seeds)")
            ax.fill_between(steps, lo, hi, color=f"C{i}", alpha=0.18)
    for ax in axes:
        for level in (-200, -150):
            ax.axhline(level, color="gray", ls="--", lw=0.8)
        ax.set(xlabel="environment steps", ylabel="evaluation return (10 fixed starts)")
        ax.grid(alpha=0.3)
    axes[0].set(title="median and interquartile band across seeds", ylim=(-1700, 0))
    last = max(max(r["eval_steps"]) for runs in results.values() for r in runs.values())
    axes[1].set(title="zoom: after 5 000 steps", xlim=(5_000, max(last, 5_001)), ylim=(-170, -95))
    axes[0].legend(loc="lower right", fontsize=9)
    fig.suptitle("DDPG on Pendulum-v1: uniform vs prioritized replay, 1-step vs 3-step returns")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(summary: dict) -> str:
    lines = ["| variant | median steps to -200 | median steps to -150 | median final | IQM final "
             "| median best | -200 by 4 000 | final >= -130 |",
             "|---|---:|---:|---:|---:|---:|:---:|:---:|"]
    for name, v in summary["variants"].items():
        fmt = lambda x: "never" if x is None else f"{x:.0f}"  # noqa: E731
        lines.append(
            f"| {LABELS.get(name, name)} | {fmt(v['median_steps_to_-200'])} | "
            f"{fmt(v['median_steps_to_-150'])} | {v['median_final_return']:.1f} | "
            f"{v['iqm_final_return']:.1f} | {v['median_best_return']:.1f} | "
            f"{'yes' if v['passes_steps_to_-200'] else 'no'} | "
            f"{'yes' if v['passes_final_return'] else 'no'} |")
    lines += ["", "Per seed (steps to -200 / final return):", "",
              "| variant | " + " | ".join(f"seed {s}" for s in summary["seeds"]) + " |",
              "|---|" + "---:|" * len(summary["seeds"])]
    for name, runs in summary["runs"].items():
        cells = [f"{runs[str(s)]['steps_to_-200']} / {runs[str(s)]['final_return']:.1f}"
                 if str(s) in runs else "-" for s in summary["seeds"]]
        lines.append(f"| {LABELS.get(name, name)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--total-steps", type=int, default=20_000)
    parser.add_argument("--reuse", action="store_true", help="keep finished runs with the same config")
    parser.add_argument("--out-dir", type=Path, default=HERE, help="where the summary files go")
    parser.add_argument("--runs-dir", type=Path, default=HERE / "runs")
    args = parser.parse_args()
    args.out_dir.mkdir(parents=True, exist_ok=True)
    commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                            cwd=HERE).stdout.strip()  # the code these runs use

    results: dict[str, dict[int, dict]] = {name: {} for name in args.variants}
    seconds: dict[str, list[float]] = {name: [] for name in args.variants}
    for seed in args.seeds:
        for name in args.variants:
            config = Config(seed=seed, total_steps=args.total_steps, **VARIANTS[name])
            run_dir = args.runs_dir / name / f"seed{seed}"
            t0 = time.perf_counter()
            if not (args.reuse and finished(run_dir, config)):
                train(config, run_dir, overwrite=True, quiet=True, progress=False)
            results[name][seed] = run_summary(run_dir)
            seconds[name].append(time.perf_counter() - t0)
            r = results[name][seed]
            print(f"{name:<11} seed {seed}: -200 at {r['steps_to_-200']}, final "
                  f"{r['final_return']:.1f} ({seconds[name][-1]:.0f} s)", flush=True)

    summary = {
        "command": "python " + " ".join(sys.argv),
        "commit": commit,
        "total_steps": args.total_steps,
        "seeds": args.seeds,
        "criteria": {"median_steps_to_-200_at_most": STEPS_TO_200_MAX,
                     "median_final_return_at_least": FINAL_MIN},
        "configs": {name: Config(total_steps=args.total_steps, **VARIANTS[name]).to_dict()
                    for name in args.variants},
        "variants": {name: variant_summary(runs) for name, runs in results.items()},
        "wall_seconds_per_run": {name: float(np.median(s)) for name, s in seconds.items()},
        "runs": {name: {str(s): r for s, r in runs.items()} for name, runs in results.items()},
    }
    (args.out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (args.out_dir / "table.md").write_text(table(summary))
    plot(results, args.out_dir / "curves.png")
    print(table(summary))
    print(f"wrote {args.out_dir / 'summary.json'}, table.md, curves.png")


if __name__ == "__main__":
    main()
