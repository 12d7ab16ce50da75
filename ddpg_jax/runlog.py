"""Metrics files of a run directory: ``metrics.jsonl`` (every record) and ``episodes.csv``.

Records hold only quantities the algorithm determines (no wall-clock times), so that the
same seed on the same machine writes identical files.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

EPISODE_FIELDS = ("episode", "step", "return", "length")


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


class RunLog:
    """Appends records to ``metrics.jsonl`` and episode rows to ``episodes.csv``."""

    def __init__(self, run_dir: str | Path):
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        self._jsonl = (run_dir / "metrics.jsonl").open("a", encoding="utf-8")
        csv_path = run_dir / "episodes.csv"
        new_csv = not csv_path.exists() or csv_path.stat().st_size == 0
        self._csv_file = csv_path.open("a", newline="", encoding="utf-8")
        self._csv = csv.writer(self._csv_file)
        if new_csv:
            self._csv.writerow(EPISODE_FIELDS)

    def write(self, kind: str, **fields: Any) -> None:
        """Writes one record ``{"kind": kind, **fields}``."""
        record = {"kind": kind, **{k: _clean(v) for k, v in fields.items()}}
        self._jsonl.write(json.dumps(record) + "\n")
        if kind == "episode":
            self._csv.writerow([fields[k] for k in EPISODE_FIELDS])

    def flush(self) -> None:
        self._jsonl.flush()
        self._csv_file.flush()

    def close(self) -> None:
        self._jsonl.close()
        self._csv_file.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Reads ``metrics.jsonl`` (a file or its run directory).

    Raises:
      ValueError: the file is missing or a line is not JSON (its number is named).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "metrics.jsonl"
    if not path.exists():
        raise ValueError(f"{str(path)!r} does not exist")
    records = []
    with path.open(encoding="utf-8") as f:
        for n, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                raise ValueError(f"{str(path)!r} line {n} is not valid JSON (truncated file?)") from None
    return records
