"""Riding out a short loss of the sweep's storage (a database restart, a network blip).

Every storage call a worker makes goes through a ``Retry``: an error of the connection
(SQLAlchemy's ``OperationalError`` and ``InterfaceError``, also when Optuna wraps them in
its ``StorageInternalError``) is retried with a growing pause, for at most
``retry_seconds`` (``$DDPG_JAX_STORAGE_RETRY_SECONDS``, default 300) from the first
failure; then the worker stops with ``StorageUnavailable``, one line that names the storage
and what to do. Only the outermost storage call retries: a call made inside another
(Optuna's RDBStorage builds each trial inside the session of the query that read it) fails
through to it, whose session is rolled back and whose retry starts clean; retried in place,
it would reuse the broken session until the window ran out. Nothing is lost: a trial whose
result could not be stored stays claimed and unfinished, and the next worker trains it
again.
"""

from __future__ import annotations

import functools
import os
import threading
import time
from collections.abc import Callable
from typing import Any

from ddpg_jax.errors import StorageUnavailable
from ddpg_jax.sweep.storage import redact, redact_text, where

RETRY_ENV = "DDPG_JAX_STORAGE_RETRY_SECONDS"
RETRY_SECONDS = 300.0
FIRST_PAUSE, LONGEST_PAUSE = 0.5, 10.0


def retry_seconds() -> float:
    """The retry window: ``$DDPG_JAX_STORAGE_RETRY_SECONDS`` or 300.

    Raises:
      ValueError: the variable is set to something other than a non-negative number.
    """
    text = os.environ.get(RETRY_ENV, "").strip()
    if not text:
        return RETRY_SECONDS
    try:
        seconds = float(text)
    except ValueError:
        seconds = -1.0
    if not 0 <= seconds < float("inf"):
        raise ValueError(f"${RETRY_ENV}={text[:40]!r} is invalid; allowed: a non-negative number of seconds")
    return seconds


def transient(e: BaseException | None) -> bool:
    """Whether ``e`` (or what it was raised from) is a lost or refused connection, or a
    session left unusable by one (``PendingRollbackError``: the connection dropped inside
    its transaction; Optuna rolls the session back as it raises, so a retried call, which
    opens a session of its own, starts clean)."""
    import sqlalchemy

    lost = (sqlalchemy.exc.OperationalError, sqlalchemy.exc.InterfaceError,
            sqlalchemy.exc.PendingRollbackError)
    while e is not None:
        if isinstance(e, lost):
            return True
        if isinstance(e, sqlalchemy.exc.DBAPIError) and e.connection_invalidated:
            return True
        e = e.__cause__
    return False


class Retry:
    """Calls a storage function, retrying it while the storage is unreachable."""

    def __init__(self, url: str, seconds: float | None = None, log: Callable[[str], None] | None = None):
        self.url = url
        self.seconds = retry_seconds() if seconds is None else seconds
        self.log = log or (lambda text: None)
        self._inside = threading.local()  # this thread is in a retried call already

    def __call__(self, fn: Callable[..., Any], *args, **kwargs) -> Any:
        if getattr(self._inside, "call", False):
            return fn(*args, **kwargs)  # nested: the outermost call retries, from a clean session
        self._inside.call = True
        try:
            return self._retried(fn, *args, **kwargs)
        finally:
            self._inside.call = False

    def _retried(self, fn: Callable[..., Any], *args, **kwargs) -> Any:
        start, pause = None, FIRST_PAUSE
        while True:
            try:
                return fn(*args, **kwargs)
            except Exception as e:
                if not transient(e):
                    raise
                now = time.monotonic()
                if start is None:
                    start = now
                    self.log(f"lost the sweep storage at {where(self.url)} ({self._reason(e)}); "
                             f"retrying for up to {self.seconds:g} s")
                left = self.seconds - (now - start)
                if left <= 0:
                    raise StorageUnavailable(
                        f"the sweep storage {redact(self.url)} ({where(self.url)}) stayed unreachable "
                        f"for {self.seconds:g} s ({self._reason(e)}); the trials in progress are "
                        f"kept unfinished; allowed: check the server, then rerun the same command "
                        f"(${RETRY_ENV} sets how long to wait)") from None
                time.sleep(min(pause, left))
                pause = min(2 * pause, LONGEST_PAUSE)

    def _reason(self, e: BaseException) -> str:
        while e.__cause__ is not None and not hasattr(e, "orig"):
            e = e.__cause__  # Optuna's StorageInternalError: the driver's error beneath it
        text = str(getattr(e, "orig", None) or e).strip()
        line = text.splitlines()[0] if text else type(e).__name__
        return redact_text(line, self.url)[:200]

    def wrap(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(fn)
        def retried(*args, **kwargs):
            return self(fn, *args, **kwargs)

        return retried


def retrying(storage, retry: Retry):
    """``storage`` (Optuna's RDBStorage) with each of its methods that opens a session of
    its own retried. Optuna's cache in front of an RDBStorage calls some of its private
    methods too, so those are wrapped as well; a method that is handed a session is not (a
    retry on a broken session cannot succeed), and one called inside another wrapped
    method does not retry on its own (``Retry`` retries the outermost call only). The
    instance keeps its class, so Optuna still puts that cache in front of it."""
    import inspect

    for name in dir(storage):
        method = getattr(storage, name, None)
        if name.startswith("__") or not inspect.ismethod(method):
            continue
        if "session" not in inspect.signature(method).parameters:
            setattr(storage, name, retry.wrap(method))
    return storage
