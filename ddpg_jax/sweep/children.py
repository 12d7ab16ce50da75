"""The other worker processes a sweep starts on this machine (``--workers N``).

A child gets the storage's password the way the parent did: the same password file where
one was given, ``DDPG_JAX_STORAGE_PASSWORD`` in its environment otherwise; never on its
command line, which every user of the machine can read in ``/proc``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from ddpg_jax.errors import WorkersFailed  # noqa: F401 (importable from here too)
from ddpg_jax.sweep.spec import SweepSpec
from ddpg_jax.sweep.storage import PASSWORD_ENV, without_password


def spawn_workers(n: int, spec: SweepSpec, sweep_dir: Path, url: str, name: str,
                  stale_seconds: float | None, password_file: str | Path | None) -> list[subprocess.Popen]:
    """``n`` more worker processes on the same study; the password goes to them in
    ``password_file`` or ``DDPG_JAX_STORAGE_PASSWORD``, never on their command line."""
    if n <= 0:
        return []
    url, password = without_password(url)
    env = dict(os.environ)
    argv = [sys.executable, "-m", "ddpg_jax.cli", "sweep", spec.path, "--dir", str(sweep_dir),
            "--storage", url, "--study", name, "--workers", "1", "--no-progress"]
    if password and password_file is not None:
        argv += ["--storage-password-file", str(Path(password_file).resolve())]
    elif password:
        env[PASSWORD_ENV] = password
    if stale_seconds is not None:
        argv += ["--stale-seconds", repr(stale_seconds)]
    return [subprocess.Popen(argv, env=env) for _ in range(n)]


def wait_for(children: list[subprocess.Popen]) -> tuple[list[int], int]:
    """Waits for every child worker: their exit statuses, and the signal that came meanwhile
    (0 if none).

    A SIGINT or SIGTERM while waiting is handed on to the children still running (each
    stops between batches and releases its claims) and the wait goes on, so no worker is
    orphaned and the caller can say the sweep was interrupted, not that workers failed.
    """
    came: list[int] = []
    if not children:
        return [], 0

    def forward(signum, _frame):
        came.append(signum)
        for c in children:
            if c.poll() is None:
                c.send_signal(signum)

    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        codes = [c.wait() for c in children]
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    return codes, came[0] if came else 0
