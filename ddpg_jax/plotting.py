"""Learning curves as PNGs: episode returns (raw and moving average) and evaluations.

matplotlib is imported when a figure is drawn, not with this module: importing it takes
a few tenths of a second, which every command that never draws would pay.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ddpg_jax.runlog import read_metrics

NOISE_NOTE = ("Training returns include the exploration noise (and usually sit below the "
              "evaluation); the evaluation runs the deterministic policy, without noise, "
              "from fixed start states.")


def default_plot_path(run_dirs: Sequence[str | Path]) -> Path:
    """Where ``ddpg-jax plot`` writes without ``--out``: ``RUN_DIR/rewards.png`` for one
    run (the figure ``train`` writes), ``plot.png`` beside the first run for several."""
    first = Path(run_dirs[0])
    return first / "rewards.png" if len(run_dirs) == 1 else first.parent / "plot.png"


def figure_title(run_dirs: Sequence[str | Path]) -> str:
    """The environment ids of the runs (from each run's config.json), for the title."""
    ids = []
    for run_dir in run_dirs:
        try:
            env_id = json.loads((Path(run_dir) / "config.json").read_text())["env_id"]
        except (OSError, ValueError, KeyError, TypeError):
            env_id = "unknown environment"
        if env_id not in ids:
            ids.append(str(env_id))
    runs = f"{len(run_dirs)} run{'s' if len(run_dirs) > 1 else ''}"
    return f"DDPG on {', '.join(ids)} ({runs})"


def moving_average(x: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (shorter at the start, never empty)."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.arange(1, x.size + 1)
    lo = np.maximum(n - window, 0)
    return (c[n] - c[lo]) / (n - lo)


def plot_runs(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    window: int = 10,
    labels: Sequence[str] | None = None,
) -> Path:
    """Plots one or more runs: left, training episode returns (faint raw, moving average);
    right, the deterministic evaluation's mean return (± std) against env steps."""
    import matplotlib

    matplotlib.use("Agg")  # files only; no display needed
    import matplotlib.pyplot as plt

    fig, (ax_train, ax_eval) = plt.subplots(1, 2, figsize=(12, 4.5))
    for i, run_dir in enumerate(run_dirs):
        records = read_metrics(run_dir)
        label = labels[i] if labels else Path(run_dir).name
        color = f"C{i % 10}"
        episodes = [r for r in records if r["kind"] == "episode"]
        evals = [r for r in records if r["kind"] == "eval"]
        if episodes:
            steps = [r["step"] for r in episodes]
            returns = [r["return"] for r in episodes]
            ax_train.plot(steps, returns, color=color, alpha=0.25, lw=0.8)
            ax_train.plot(steps, moving_average(returns, window), color=color, label=label)
        if evals:
            steps = np.array([r["step"] for r in evals])
            mean = np.array([r["mean_return"] for r in evals])
            std = np.array([r["std_return"] for r in evals])
            ax_eval.plot(steps, mean, color=color, marker="o", ms=3, label=label)
            ax_eval.fill_between(steps, mean - std, mean + std, color=color, alpha=0.15)
    ax_train.set(xlabel="environment steps", ylabel="episode return (with exploration noise)",
                 title=f"Training episodes (faint: raw; line: moving average of {window})")
    ax_eval.set(xlabel="environment steps", ylabel="mean return (± std)",
                title="Deterministic evaluation")
    for ax in (ax_train, ax_eval):
        ax.grid(alpha=0.3)
        if len(run_dirs) <= 10 and ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.suptitle(figure_title(run_dirs))
    fig.text(0.5, 0.01, NOISE_NOTE, ha="center", va="bottom", fontsize=8, color="0.35")
    # Fixed margins rather than tight_layout, which lays the text out twice and is a
    # tenth of a second of every short run.
    fig.subplots_adjust(left=0.075, right=0.985, bottom=0.17, top=0.86, wspace=0.22)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
