"""What a long command shows and hears on the terminal: a rich progress bar,
SIGINT/SIGTERM turned into a request to stop at the next safe point, and the two ways a
training run ends early (``TrainingInterrupted``, ``TrainingDiverged``), shared by the
host loop and the on-device driver."""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any

from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted  # noqa: F401 (importable from here too)

# The training bar's fields: (column format, field, initial value).
TRAIN_FIELDS = (
    ("{task.fields[rate]:>6.0f} steps/s", "rate", 0.0),
    ("return {task.fields[ret]:>8.1f}", "ret", float("nan")),
    ("eval {task.fields[ev]:>8.1f}", "ev", float("nan")),
)


class Progress:
    """A rich progress bar (by default with the last episode return, the last evaluation
    and env steps/s); with ``enabled=False`` it only prints ``log`` lines to stderr.

    Args:
      total: the count at the end (None: unknown).
      enabled: show the bar.
      start: the count at the start.
      label: the bar's name.
      fields: ``(column format, field, initial value)`` of the extra columns.
    """

    def __init__(self, total: int | None, enabled: bool, start: int = 0, label: str = "train",
                 fields: tuple[tuple[str, str, float], ...] = TRAIN_FIELDS):
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )
        from rich.progress import Progress as Bar

        self.bar = Bar(
            TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(),
            *(TextColumn(fmt) for fmt, _, _ in fields),
            TimeElapsedColumn(), TimeRemainingColumn(),
            transient=False, console=None,
        )
        self.task = self.bar.add_task(label, total=total, completed=start,
                                      **{name: value for _, name, value in fields})
        self.bar.start()

    def update(self, step: int, **fields: float) -> None:
        if self.enabled:
            self.bar.update(self.task, completed=step, **fields)

    def log(self, message: str) -> None:
        if self.enabled:
            self.bar.console.log(message)
        else:
            print(message, file=sys.stderr, flush=True)

    def stop(self) -> None:
        if self.enabled:
            self.bar.stop()


class StopSignals:
    """SIGINT/SIGTERM ask the loop to stop after the current step; a second one stops now.

    ``signum`` is the first signal received (None until then). The handlers are
    installed only in the main thread (Python's rule), never over an ignored signal
    (``nohup``, or a shell's background job), and the previous ones are restored on
    exit. Nested in another (a sweep's worker around each run it trains), it starts
    with the outer one's signal and hands its own to it, so that neither loses a signal
    to the other."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self.previous: dict[int, Any] = {}
        self.outer: StopSignals | None = None

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                current = signal.getsignal(s)
                if current is signal.SIG_IGN:
                    continue
                if isinstance(getattr(current, "__self__", None), StopSignals):
                    self.outer = current.__self__
                    self.signum = self.signum or self.outer.signum
                self.previous[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            # Second signal: stop at once. Checkpoints are written to a temporary file
            # and renamed, so whatever is cut short here cannot corrupt them.
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        self.signum = signum
        if self.outer is not None and self.outer.signum is None:
            self.outer.signum = signum

    def __exit__(self, *exc: Any) -> None:
        for s, handler in self.previous.items():
            signal.signal(s, handler)
