"""The package's exceptions, in one place that imports nothing else of the package.

Each is a ``ValueError`` where the input is at fault (the command line prints its one
line and exits 2), and carries an ``exit_code`` where another status is due.

- ``CheckpointError``: a checkpoint that cannot be loaded (the file and the reason);
  ``NonFiniteParameters``, one whose parameters are not all finite (exit 1).
- ``RunDirBusy``: another process holds the run directory's lock.
- ``TrainingInterrupted``: SIGINT or SIGTERM stopped training (exit 130 or 143).
- ``TrainingDiverged``: a loss, the action or a parameter became non-finite (exit 1).
- ``ParityError``: the JAX and PyTorch implementations disagree on what happens.
- ``SweepFileError``, ``StorageError``: a sweep file or a storage URL that cannot be used.
"""

from __future__ import annotations

import signal
from pathlib import Path


class CheckpointError(ValueError):
    """A checkpoint that cannot be loaded; the message names the file and the reason."""


class NonFiniteParameters(CheckpointError):
    """A checkpoint whose parameters are not all finite (training never saves one)."""

    exit_code = 1  # a wrong result refused, not a usage error


class RunDirBusy(ValueError):
    """Another process holds the run directory's lock."""


class TrainingInterrupted(Exception):
    """SIGINT or SIGTERM stopped training; a checkpoint of the last finished step was written."""

    def __init__(self, signum: int, step: int, checkpoint: Path | None, run_dir: Path,
                 where: str | None = None):
        self.signum, self.step, self.checkpoint, self.run_dir = signum, step, checkpoint, run_dir
        self.exit_code = 128 + signum  # the shell's convention: 130 for SIGINT, 143 for SIGTERM
        if where is None:
            where = f"at step {step}; " + (f"wrote {checkpoint}" if checkpoint else "no checkpoint written")
        super().__init__(f"{signal.Signals(signum).name} {where}")


class TrainingDiverged(RuntimeError):
    """A loss, the action or a parameter became non-finite; nothing after it was saved."""

    exit_code = 1


class ParityError(RuntimeError):
    """The two implementations disagree on what happens (not only by how much)."""


class SweepFileError(ValueError):
    """A sweep file that cannot run: the file, the key and the reason."""


class StorageError(ValueError):
    """A storage URL that is malformed, carries a password, or cannot be reached."""


class StorageUnavailable(StorageError):
    """The sweep's storage stayed unreachable for the whole retry window."""

    exit_code = 1  # not a usage error: the same command works once the server is back


class WorkersFailed(RuntimeError):
    """Other worker processes of this machine ended with an error (their trials were
    finished by this one or are left to the next)."""
