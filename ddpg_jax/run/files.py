"""A run's own files besides its metrics and checkpoints: ``config.json`` first (and, for
a run of an on-device batch, ``batch.json``), and the final outputs ``eval.json``,
``rewards.png`` and ``timing.json`` last (``FINAL_FILES``).

Every loop writes them here, from the run's evaluation history: ``eval.json`` is the
final evaluation with the run's ``convergence_step`` and ``best_mean_return``;
``timing.json`` holds the wall-clock figures, kept apart so the other files are
reproducible bit for bit.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

from ddpg_jax.atomic import write_atomic
from ddpg_jax.config import Config
from ddpg_jax.evaluation import convergence_step
from ddpg_jax.plotting import plot_runs

CONFIG_FILE = "config.json"
BATCH_FILE = "batch.json"
BATCH_NOTE = (
    "the runs of a batch (a chunk of an on-device batch, or the host vector loop's runs) "
    "advance together, in one vmapped call per segment or env step (on the device, sharded "
    "over `devices` devices); batch-mates change the float32 rounding of its batched matmuls, "
    "so this run's config and seed alone give other numbers: reproducing it means rerunning "
    "its chunk (these runs, in this order, from config.json with each one's seed and values)"
)


def write_config(run_dir: Path, config: Config) -> None:
    """``run_dir/config.json``: the run's config."""
    write_atomic(run_dir / CONFIG_FILE, json.dumps(config.to_dict(), indent=2) + "\n")


def write_batch(run_dir: Path, name: str, runs: list[dict[str, Any]], step: int,
                devices: int | None = None) -> None:
    """``run_dir/batch.json``: the batch run ``name`` trains in, what reproducing it takes.

    Evaluation and ``--resume`` read only ``config.json`` and the checkpoints; this file
    is a record. A resume from ``step`` whose batch differs (its diverged runs left out)
    adds the new membership under ``resumed``.

    Args:
      run_dir: the run's directory.
      name: the run's name in the batch.
      runs: every run of the call it trains in (its chunk of the batch) in order,
        ``{"name", "seed", **varying values}``.
      step: the env step the batch starts (0) or resumes from.
      devices: the devices the runs axis is sharded over (recorded where given).
    """
    path = run_dir / BATCH_FILE
    record: dict[str, Any] = {"run": name, "note": BATCH_NOTE, "runs": runs}
    if devices is not None:
        record["devices"] = devices
    earlier = None
    if step:
        with contextlib.suppress(OSError, ValueError):  # missing or unreadable: write anew
            earlier = json.loads(path.read_text())
    if isinstance(earlier, dict) and isinstance(earlier.get("runs"), list):
        resumed = list(earlier.get("resumed") or [])
        if (resumed[-1].get("runs") if resumed else earlier["runs"]) != runs:
            resumed.append({"from_step": step, "runs": runs})
        record["runs"] = earlier["runs"]
        if resumed:
            record["resumed"] = resumed
    write_atomic(path, json.dumps(record, indent=2, allow_nan=False) + "\n")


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
