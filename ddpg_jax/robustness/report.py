"""A robustness grid's table (CSV, JSON, printed) and figure (a heatmap per axis pair,
or a strip per swept axis)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.atomic import atomic_open, write_atomic
from ddpg_jax.robustness.grid import Grid, varied
from ddpg_jax.stats import bootstrap_ci, iqm

FILES = ("robustness.csv", "robustness.json", "robustness.png")


def summarize(grid: Grid, returns: np.ndarray) -> list[dict[str, Any]]:
    """One row per cell from ``returns [runs, cells, episodes]``.

    Several runs: the IQM over the runs of each run's mean return, and the 95%
    percentile-bootstrap CI of that IQM over runs (``stats``). One run: the mean over its
    episodes, and the bootstrap CI of that mean over episodes.
    """
    rows = []
    for c, cell in enumerate(grid.cells):
        per_run = returns[:, c].mean(axis=1)
        if len(per_run) > 1:
            point, (low, high) = iqm(per_run), bootstrap_ci(per_run, iqm)
        else:
            point, (low, high) = float(per_run[0]), bootstrap_ci(returns[0, c])
        rows.append({**varied(grid, cell), "value": point, "ci_low": low, "ci_high": high,
                     "run_means": [float(v) for v in per_run], "condition": cell})
    return rows


def table_text(grid: Grid, rows: list[dict[str, Any]], statistic: str) -> str:
    """The printed table: the axes, the statistic and its CI."""
    names = list(grid.axes)
    lines = ["  ".join(f"{n:>12}" for n in names) + f"  {statistic:>10}  {'95% CI':>21}"]
    for row in rows:
        values = "  ".join(f"{row[n]:>12g}" for n in names)
        lines.append(f"{values}  {row['value']:10.1f}  [{row['ci_low']:9.1f}, {row['ci_high']:9.1f}]")
    return "\n".join(lines)


def write_outputs(out: Path, grid: Grid, rows: list[dict[str, Any]], meta: dict[str, Any]) -> list[Path]:
    """Writes ``robustness.csv``, ``.json`` and ``.png`` into ``out`` (atomically)."""
    out.mkdir(parents=True, exist_ok=True)
    names = list(grid.axes)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow([*names, meta["statistic"], "ci_low", "ci_high", "run_means"])
    for row in rows:
        writer.writerow([*(row[n] for n in names), row["value"], row["ci_low"], row["ci_high"],
                         " ".join(f"{v:.6g}" for v in row["run_means"])])
    paths = [write_atomic(out / FILES[0], buf.getvalue())]
    doc = {**meta, "axes": {k: list(v) for k, v in grid.axes.items()}, "product": grid.product, "cells": rows}
    paths.append(write_atomic(out / FILES[1], json.dumps(doc, indent=2, allow_nan=False) + "\n"))
    paths.append(_figure(out / FILES[2], grid, rows, meta))
    return paths


def _alone(rows: list[dict[str, Any]], name: str, nominal: dict[str, float]) -> list[dict[str, Any]]:
    """The rows of a sweep where only ``name`` may differ from nominal."""
    return [r for r in rows if all(v == nominal[k] for k, v in r["condition"].items() if k != name)]


def _figure(path: Path, grid: Grid, rows: list[dict[str, Any]], meta: dict[str, Any]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(grid.axes)
    if grid.product and len(names) == 2:
        panels = [(names[0], names[1], rows)]
    else:  # each axis alone (a sweep or a 1-D grid): a strip each
        panels = [(name, None, rows if grid.product else _alone(rows, name, meta["nominal"]))
                  for name in names]
    fig, axs = plt.subplots(len(panels), 1, figsize=(6.5, 1.2 + 1.6 * len(panels)), squeeze=False)
    values = np.array([r["value"] for r in rows])
    vmin, vmax = float(values.min()), float(values.max())
    for ax, (x, y, subset) in zip(axs[:, 0], panels, strict=True):
        xs = list(grid.axes[x])
        ys = list(grid.axes[y]) if y else [None]
        cells = np.full((len(ys), len(xs)), np.nan)
        for r in subset:
            if r[x] in xs and (y is None or r[y] in ys):
                cells[ys.index(r[y]) if y else 0, xs.index(r[x])] = r["value"]
        image = ax.imshow(cells, cmap="viridis", vmin=vmin, vmax=vmax, aspect="auto", origin="lower")
        for (j, i), v in np.ndenumerate(cells):
            if np.isfinite(v):
                ax.text(i, j, f"{v:.0f}", ha="center", va="center", fontsize=8, color="w")
        ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
        ax.set_xlabel(x)
        ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys] if y else [""])
        ax.set_ylabel(y or "")
        fig.colorbar(image, ax=ax, label=meta["statistic"])
    fig.suptitle(f"{meta['env_id']}: {meta['statistic']} over {len(meta['runs'])} run(s), "
                 f"{meta['episodes']} episodes per cell", fontsize=9)
    fig.tight_layout()
    with atomic_open(path, "wb", suffix=".tmp.png") as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)
    return path
