"""Learning curves as PNGs: episode returns (raw and moving average) and evaluations.

The figure is written atomically (``atomic.atomic_open``); a metrics file that holds no
curve, or a record without its fields, is refused naming the file and the field.
matplotlib is imported when a figure is drawn, not with this module: importing it takes
a few tenths of a second, which every command that never draws would pay.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ddpg_jax.atomic import atomic_open
from ddpg_jax.runlog import read_metrics

NOISE_NOTE = ("Training returns include the exploration noise (and usually sit below the "
              "evaluation); the evaluation runs the deterministic policy, without noise, "
              "from fixed start states.")


def default_plot_path(run_dirs: Sequence[str | Path]) -> Path:
    """Where ``ddpg-jax plot`` writes without ``--out``, outside the run directories (it
    only reads them): ``RUN_DIR.png`` beside the run for one run, ``plot.png`` beside the
    first run for several."""
    first = Path(run_dirs[0])
    if first.name in ("", ".", ".."):
        first = first.resolve()
    return first.with_name(first.name + ".png") if len(run_dirs) == 1 else first.parent / "plot.png"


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

# Fields of the plotted records: kind -> the numeric fields read from each.
# How runlog writes non-finite floats (JSON has no NaN).
_NON_FINITE = ("nan", "inf", "-inf")
_FIELDS = {"episode": ("step", "return"), "eval": ("step", "mean_return", "std_return")}


def moving_average(x: Sequence[float], window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (shorter at the start, never empty)."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    n = np.arange(1, x.size + 1)
    lo = np.maximum(n - window, 0)
    return (c[n] - c[lo]) / (n - lo)


def plot_path(out: str | Path) -> Path:
    """The file ``plot_runs`` writes for ``out``: ``out`` itself, or ``out.png`` when it has
    no suffix (an existing directory named as ``out`` included, as matplotlib would).

    Raises:
      ValueError: a suffix matplotlib cannot write.
    """
    out = Path(out)
    if not out.suffix or out.is_dir():
        out = out.with_name(out.name + ".png")
    fmt = out.suffix[1:].lower()
    from matplotlib.backend_bases import FigureCanvasBase  # deferred: see the module docstring

    supported = FigureCanvasBase.get_supported_filetypes()
    if fmt not in supported:
        raise ValueError(f"out={str(out)!r} has suffix {out.suffix!r}; allowed: "
                         f"{', '.join('.' + k for k in sorted(supported))}")
    return out


def _series(run_dir: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """The episode and evaluation curves of a run: ``{kind: {field: values}}``.

    Raises:
      ValueError: naming the file, line and field of a record that is not a table, has no
        ``kind``, or lacks a numeric field; or a file with no episode or evaluation.
    """
    path = Path(run_dir) / "metrics.jsonl" if Path(run_dir).is_dir() else Path(run_dir)
    out: dict[str, dict[str, list[float]]] = {k: {f: [] for f in v} for k, v in _FIELDS.items()}
    for n, record in enumerate(read_metrics(path), start=1):
        if not isinstance(record, dict) or not isinstance(record.get("kind"), str):
            raise ValueError(f"{str(path)!r} record {n} has no 'kind' field; "
                             "allowed: the records `ddpg-jax train` writes")
        for field in _FIELDS.get(record["kind"], ()):
            value = record.get(field)
            if value in _NON_FINITE:
                value = float(value)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{str(path)!r} record {n} ({record['kind']}): field {field!r} "
                                 f"is {_short(value)}, not a number")
            out[record["kind"]][field].append(float(value))
    if not out["episode"]["step"] and not out["eval"]["step"]:
        raise ValueError(f"{str(path)!r} holds no episode or evaluation record; nothing to plot")
    return {k: {f: np.asarray(v, np.float64) for f, v in fields.items()} for k, fields in out.items()}


def _short(value) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def plot_runs(
    run_dirs: Sequence[str | Path],
    out: str | Path,
    window: int = 10,
    labels: Sequence[str] | None = None,
) -> Path:
    """Plots one or more runs: left, training episode returns (faint raw, moving average);
    right, the deterministic evaluation's mean return (± std) against env steps.

    Returns:
      The file written (``plot_path(out)``).

    Raises:
      ValueError: as ``plot_path`` and for a metrics file that cannot be plotted (missing,
        not JSON lines, a record without its fields, no records).
      OSError: the figure cannot be written.
    """
    out = plot_path(out)
    series = [_series(run_dir) for run_dir in run_dirs]  # every file checked before drawing
    import matplotlib

    matplotlib.use("Agg")  # files only; no display needed
    import matplotlib.pyplot as plt

    fig, (ax_train, ax_eval) = plt.subplots(1, 2, figsize=(12, 4.5))
    for i, (run_dir, s) in enumerate(zip(run_dirs, series)):
        label = labels[i] if labels else Path(run_dir).name
        color = f"C{i % 10}"
        episodes, evals = s["episode"], s["eval"]
        if episodes["step"].size:
            ax_train.plot(episodes["step"], episodes["return"], color=color, alpha=0.25, lw=0.8)
            ax_train.plot(episodes["step"], moving_average(episodes["return"], window),
                          color=color, label=label)
        if evals["step"].size:
            steps, mean, std = evals["step"], evals["mean_return"], evals["std_return"]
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
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(out, "wb") as f:
            fig.savefig(f, dpi=110, format=out.suffix[1:].lower())
    finally:
        plt.close(fig)
    return out
