"""Metrics files of a run directory: ``metrics.jsonl`` (every record) and ``episodes.csv``.

Records hold only quantities the algorithm determines (no wall-clock times), so that the
same seed on the same machine writes identical files.

A checkpoint records ``RunLog.position()``: each file's length and the SHA-256 of its
contents at that moment. Resuming calls ``rewind`` with it, which checks that the files
still begin with exactly those bytes and cuts off whatever was written after the
checkpoint, so a resumed run appends to the files as if it had never stopped.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
from pathlib import Path
from typing import Any

EPISODE_FIELDS = ("episode", "step", "return", "length")
LOG_FILES = ("metrics.jsonl", "episodes.csv")


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


class _Appender:
    """A file opened for appending bytes that knows its length and running SHA-256."""

    def __init__(self, path: Path):
        self.path = path
        self.sha = hashlib.sha256()
        self.size = 0
        if path.exists():
            with path.open("rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    self.sha.update(chunk)
                    self.size += len(chunk)
        self.file = path.open("ab")

    def write(self, text: str) -> None:
        data = text.encode("utf-8")
        with self._named():
            self.file.write(data)
        self.sha.update(data)
        self.size += len(data)

    def flush(self, sync: bool = False) -> None:
        with self._named():
            self.file.flush()
            if sync:
                os.fsync(self.file.fileno())

    def close(self) -> None:
        with self._named():
            self.file.close()

    @contextlib.contextmanager
    def _named(self):
        """An OSError here (a full disk) names this file, which a file object's does not."""
        try:
            yield
        except OSError as e:
            if e.filename is not None or e.errno is None:
                raise
            out = type(e)(e.errno, e.strerror, str(self.path))
            out.add_note("operation: write")
            raise out from None

    def position(self) -> dict[str, Any]:
        return {"bytes": self.size, "sha256": self.sha.hexdigest()}


class RunLog:
    """Appends records to ``metrics.jsonl`` and episode rows to ``episodes.csv``.

    A ``tracker`` (an object with ``write(record)`` and ``close()``, such as
    ``tracking.TensorBoardTracker``) gets each record after it is written, and is closed
    with the log.
    """

    def __init__(self, run_dir: str | Path, tracker: Any = None):
        self._tracker = tracker
        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        self._jsonl = _Appender(run_dir / "metrics.jsonl")
        self._csv = _Appender(run_dir / "episodes.csv")
        if self._csv.size == 0:
            self._csv.write(_csv_row(EPISODE_FIELDS))

    def write(self, kind: str, **fields: Any) -> None:
        """Writes one record ``{"kind": kind, **fields}``."""
        record = {"kind": kind, **{k: _clean(v) for k, v in fields.items()}}
        self._jsonl.write(json.dumps(record) + "\n")
        if kind == "episode":
            self._csv.write(_csv_row([fields[k] for k in EPISODE_FIELDS]))
        if self._tracker is not None:
            self._tracker.write(record)

    def position(self) -> dict[str, dict[str, Any]]:
        """Length and SHA-256 of what has been written to each file (for a checkpoint)."""
        return {"metrics.jsonl": self._jsonl.position(), "episodes.csv": self._csv.position()}

    def flush(self) -> None:
        self._jsonl.flush()
        self._csv.flush()

    def sync(self) -> None:
        """Flushes and forces the files to disk (before a checkpoint vouches for them)."""
        self._jsonl.flush(sync=True)
        self._csv.flush(sync=True)

    def close(self) -> None:
        try:
            self._jsonl.close()
        finally:
            try:
                self._csv.close()
            finally:
                if self._tracker is not None:
                    self._tracker.close()

    def __enter__(self) -> RunLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _csv_row(values) -> str:
    out = io.StringIO()
    csv.writer(out).writerow(values)
    return out.getvalue()


def rewind(run_dir: str | Path, position: Any, source: str = "the checkpoint") -> None:
    """Cuts ``metrics.jsonl`` and ``episodes.csv`` back to ``position`` (from ``RunLog.position``).

    Both files are checked before either is changed.

    Raises:
      ValueError: a file is missing, shorter than ``position`` says, or its first
        bytes differ from what ``source`` recorded (truncated, edited or replaced).
    """
    run_dir = Path(run_dir)
    cuts = []
    for name in LOG_FILES:
        path = run_dir / name
        entry = position.get(name) if isinstance(position, dict) else None
        if not (
            isinstance(entry, dict)
            and isinstance(entry.get("bytes"), int)
            and entry["bytes"] >= 0
            and isinstance(entry.get("sha256"), str)
        ):
            raise ValueError(f"{source} does not record the length of {name}")
        want = entry["bytes"]
        if not path.exists():
            raise ValueError(f"{str(path)!r} does not exist; {source} covers {want} bytes of it")
        size = path.stat().st_size
        if size < want:
            raise ValueError(
                f"{str(path)!r} is truncated: {size} bytes, but {source} covers {want}; "
                "cannot resume this run exactly"
            )
        sha = hashlib.sha256()
        with path.open("rb") as f:
            left = want
            while left:
                chunk = f.read(min(left, 1 << 20))
                if not chunk:
                    break
                sha.update(chunk)
                left -= len(chunk)
        if sha.hexdigest() != entry["sha256"]:
            raise ValueError(
                f"{str(path)!r} differs from what {source} recorded (edited or replaced); "
                "cannot resume this run exactly"
            )
        cuts.append((path, want, size))
    for path, want, size in cuts:
        if size != want:
            with path.open("r+b") as f:
                f.truncate(want)


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """Reads ``metrics.jsonl`` (a file or its run directory).

    Raises:
      ValueError: the file is missing or a line is not UTF-8 JSON (its number is named).
    """
    path = Path(path)
    if path.is_dir():
        path = path / "metrics.jsonl"
    if not path.exists():
        raise ValueError(f"{str(path)!r} does not exist")
    records = []
    with path.open("rb") as f:
        for n, raw in enumerate(f, start=1):
            if not raw.strip():
                continue
            try:
                records.append(json.loads(raw.decode("utf-8")))
            except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
                raise ValueError(f"{str(path)!r} line {n} is not valid JSON (truncated file?)") from None
    return records
