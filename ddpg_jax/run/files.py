"""A run's own files besides its metrics and checkpoints: ``config.json`` first, and the
final outputs ``eval.json``, ``rewards.png`` and ``timing.json`` last (``FINAL_FILES``).

Every loop writes them here, from the run's evaluation history: ``eval.json`` is the
final evaluation with the run's ``convergence_step`` and ``best_mean_return``;
``timing.json`` holds the wall-clock figures, kept apart so the other files are
reproducible bit for bit.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ddpg_jax.atomic import write_atomic
from ddpg_jax.config import Config
from ddpg_jax.evaluation import convergence_step
from ddpg_jax.plotting import plot_runs

CONFIG_FILE = "config.json"


def write_config(run_dir: Path, config: Config) -> None:
    """``run_dir/config.json``: the run's config."""
    write_atomic(run_dir / CONFIG_FILE, json.dumps(config.to_dict(), indent=2) + "\n")


def read_config(run_dir: str | Path) -> Config:
    """The config in ``run_dir/config.json``.

    Raises:
      ValueError: a missing or invalid ``config.json``.
    """
    run_dir = Path(run_dir)
    path = run_dir / CONFIG_FILE
    if not path.exists():
        raise ValueError(f"run_dir={str(run_dir)!r} holds no config.json; not a ddpg_jax run directory")
    try:
        values = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{str(path)!r} is not valid JSON: {e}") from None
    return Config.from_dict(values, source=str(path))


def write_outputs(run_dir: Path, final: dict[str, Any], evals: list[dict[str, Any]],
                  timing: dict[str, Any], extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Writes ``eval.json``, ``rewards.png`` and ``timing.json``, in that order.

    Args:
      run_dir: the run's directory (its ``metrics.jsonl`` is already written).
      final: the final evaluation (``{"step", **evaluation.evaluate(...)}``).
      evals: the run's evaluation history, ``[{"step", "mean_return", ...}]``, in order.
      timing: the wall-clock figures.
      extra: more fields for ``eval.json``, after the run's figures.

    Returns:
      What ``eval.json`` holds.
    """
    final = dict(final)
    final["convergence_step"] = convergence_step(
        [e["step"] for e in evals], [e["mean_return"] for e in evals]
    )
    final["best_mean_return"] = max(e["mean_return"] for e in evals)
    final.update(extra or {})
    write_atomic(run_dir / "eval.json", json.dumps(final, indent=2, allow_nan=False) + "\n")
    plot_runs([run_dir], run_dir / "rewards.png")
    write_atomic(run_dir / "timing.json", json.dumps(timing, indent=2, allow_nan=False) + "\n")
    return final
