"""Where a sweep's study lives, and how its trials are claimed exactly once.

The storage is Optuna's (an SQLAlchemy URL): by default an SQLite file in the sweep's
directory, or a PostgreSQL server that any number of machines' workers share. A URL never
carries its password: it comes from ``DDPG_JAX_STORAGE_PASSWORD`` or a file
(``--storage-password-file``), and every URL this module prints or stores is
``redact``-ed, so the password appears in no log, report, run directory or process title.

Claims. Optuna's own hand-out of waiting trials reads, then writes: two workers can read
the same waiting trial, and on SQLite both can then take it. So each trial is claimed in
a table of our own in the same database, ``ddpg_jax_claims``, whose primary key is (study,
trial number): the INSERT of a claim succeeds for exactly one worker. A worker renews its
claims' heartbeat every few seconds; a claim whose worker is gone (same host and its
process has ended, or no heartbeat for ``STALE_SECONDS``) is taken over with a
compare-and-swap UPDATE on its attempt counter, again by exactly one worker.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from ddpg_jax.errors import StorageError  # noqa: F401 (importable from here too)

PASSWORD_ENV = "DDPG_JAX_STORAGE_PASSWORD"
STALE_SECONDS = 120.0
HEARTBEAT_SECONDS = 10.0
DEFAULT_DB = "study.db"


def default_url(sweep_dir: str | Path) -> str:
    return f"sqlite:///{Path(sweep_dir).resolve() / DEFAULT_DB}"


# A query parameter whose name holds one of these carries a secret (libpq's password and
# sslpassword, MySQL's passwd, a token): refused in --storage, masked wherever shown.
# Paths to secrets (passfile, sslkey) are not secrets and are shown.
SECRET_WORDS = ("password", "passwd", "pwd", "secret", "token")
MASK = "***"


def _secret_key(key: str) -> bool:
    return any(word in key.lower() for word in SECRET_WORDS)


def _secrets(url: str) -> list[str]:
    """The secret values in ``url``: its password and its secret query parameters."""
    from sqlalchemy.engine import make_url

    try:
        u = make_url(url)
    except Exception:
        return []
    values = [u.password] if u.password else []
    for key, value in u.query.items():
        if _secret_key(key):
            values += [value] if isinstance(value, str) else list(value)
    return [v for v in values if v]


def redact(url: str) -> str:
    """``url`` as it may be shown: its password and every secret query parameter's value
    replaced by ``***``. The one function that every printed or stored URL goes through."""
    from sqlalchemy.engine import make_url

    try:
        u = make_url(url)
    except Exception:  # not a URL at all: show only a scheme that looks like one
        scheme = url.split("://", 1)[0] if "://" in url else ""
        return (scheme if scheme.replace("+", "").isalnum() and len(scheme) < 40 else "?") + "://…"
    query = {k: (MASK if _secret_key(k) else v) for k, v in u.query.items()}
    text = u.set(query=query).render_as_string(hide_password=True)
    return text.replace("%2A%2A%2A", MASK)


def redact_text(text: str, url: str) -> str:
    """``text`` (a driver's message, say) with ``url`` and each of its secrets masked."""
    text = text.replace(url, redact(url))
    for secret in sorted(_secrets(url), key=len, reverse=True):
        text = text.replace(secret, MASK)
    return text


def without_password(url: str) -> tuple[str, str | None]:
    """``url`` with its password taken out, and the password (None where it has none).

    ``URL.set(password=None)`` keeps the password in SQLAlchemy 2.1, so the URL is rebuilt
    from its other parts."""
    from sqlalchemy.engine import URL, make_url

    u = make_url(url)
    bare = URL.create(u.drivername, username=u.username, host=u.host, port=u.port,
                      database=u.database, query=u.query)
    return bare.render_as_string(hide_password=False), u.password


def resolve_url(url: str | None, sweep_dir: str | Path, password_file: str | Path | None = None) -> str:
    """The full URL to connect with: ``url`` (default: SQLite in ``sweep_dir``) with the
    password from ``password_file`` or ``$DDPG_JAX_STORAGE_PASSWORD`` filled in.

    Raises:
      StorageError: a malformed URL, or one with a password written into it.
    """
    from sqlalchemy.engine import make_url

    if url is None:
        return default_url(sweep_dir)
    try:
        parsed = make_url(url)
    except Exception:
        raise StorageError(f"--storage {redact(url)!r} is not a storage URL; allowed: e.g. "
                           "sqlite:///sweep.db or postgresql://USER@HOST/DB") from None
    secret = [f"?{k}=" for k in parsed.query if _secret_key(k)]
    if parsed.password is not None or secret:
        what = "a password" if parsed.password is not None else f"a secret ({secret[0]}…)"
        raise StorageError(
            f"--storage {redact(url)!r} has {what} in it, which would show in the process "
            f"list and logs; allowed: a URL without it, the password in ${PASSWORD_ENV} or in "
            "--storage-password-file")
    password = None
    if password_file is not None:
        try:
            password = Path(password_file).read_text(encoding="utf-8").strip()
        except OSError as e:
            raise StorageError(f"--storage-password-file {str(password_file)!r} cannot be read: "
                               f"{e.strerror or e}") from None
    elif os.environ.get(PASSWORD_ENV):
        password = os.environ[PASSWORD_ENV]
    if password:
        parsed = parsed.set(password=password)
    if parsed.drivername == "postgresql":
        parsed = parsed.set(drivername=_postgres_driver())
    return parsed.render_as_string(hide_password=False)


def _postgres_driver() -> str:
    """``postgresql+psycopg2`` where only psycopg2 is installed: SQLAlchemy 2.1 takes a
    bare ``postgresql://`` to mean psycopg 3, the ``postgres`` extra installs psycopg2."""
    import importlib.util

    if importlib.util.find_spec("psycopg") is None and importlib.util.find_spec("psycopg2") is not None:
        return "postgresql+psycopg2"
    return "postgresql"


def where(url: str) -> str:
    """The storage as a person knows it: the SQLite file, or the server's host and port."""
    from sqlalchemy.engine import make_url

    u = make_url(url)
    if u.get_backend_name() == "sqlite":
        return f"the SQLite file {u.database!r}"
    return f"{u.get_backend_name()} server {u.host or 'localhost'}:{u.port or 'default port'}"


def open_storage(url: str, attempts: int = 5):
    """Optuna's RDB storage on ``url``, with our claims table created beside its tables.

    Raises:
      StorageError: it cannot be reached (one line naming the host, never the password).
    """
    import optuna
    import sqlalchemy

    kwargs: dict[str, Any] = {}
    if url.startswith("sqlite"):
        kwargs = {"connect_args": {"timeout": 60}}
    else:
        kwargs = {"pool_pre_ping": True, "connect_args": {"connect_timeout": 10}}
    last = ""
    for attempt in range(attempts):  # workers starting together race to create the tables
        try:
            storage = optuna.storages.RDBStorage(url, engine_kwargs=kwargs)
            _CLAIMS.metadata.create_all(storage.engine, checkfirst=True)
            return storage
        except sqlalchemy.exc.DBAPIError as e:
            last = _reason(e, url)
            if not _a_race(last):
                raise StorageError(f"cannot reach the sweep storage at {where(url)}: {last}") from None
        except sqlalchemy.exc.ArgumentError as e:
            raise StorageError(f"--storage {redact(url)!r} is not usable: {_reason(e, url)}") from None
        except ImportError:
            raise StorageError(f"--storage {redact(url)!r} needs a database driver that is not "
                               'installed; allowed: pip install "ddpg_jax[postgres]" (psycopg2) '
                               "for PostgreSQL") from None
        time.sleep(0.2 * (attempt + 1))
    raise StorageError(f"cannot set up the sweep storage at {where(url)}: {last}")


def _reason(e, url: str) -> str:
    """The driver's first line, with the URL's secrets (if it echoes them) masked."""
    text = str(getattr(e, "orig", None) or e).strip()
    return redact_text(text.splitlines()[0] if text else type(e).__name__, url)


def _a_race(reason: str) -> bool:
    """Errors of two workers creating the same tables at once, or of a busy SQLite file."""
    return any(k in reason.lower() for k in ("already exists", "duplicate", "unique", "locked"))


class _ClaimsTable:
    def __init__(self):
        import sqlalchemy as sa

        self.metadata = sa.MetaData()
        self.table = sa.Table(
            "ddpg_jax_claims", self.metadata,
            sa.Column("study", sa.String(512), primary_key=True),
            sa.Column("trial", sa.Integer, primary_key=True),
            sa.Column("worker", sa.String(128), nullable=False),
            sa.Column("host", sa.String(256), nullable=False),
            sa.Column("pid", sa.Integer, nullable=False),
            sa.Column("heartbeat", sa.Float, nullable=False),
            sa.Column("attempt", sa.Integer, nullable=False),
            sa.Column("done", sa.Boolean, nullable=False),
        )


class _Lazy:
    """The claims table, built on first use (sqlalchemy is imported only by sweeps)."""

    def __getattr__(self, name):
        table = _ClaimsTable()
        globals()["_CLAIMS"] = table
        return getattr(table, name)


_CLAIMS: Any = _Lazy()


class Claims:
    """This worker's claims on the trials of one study. ``retry(fn)`` runs each of its
    database calls (``retry.Retry``: riding out a lost connection); default: once."""

    def __init__(self, storage, study: str, stale_seconds: float = STALE_SECONDS, retry=None):
        self.engine = storage.engine
        self.study = study
        self.stale_seconds = stale_seconds
        self.retry = retry or (lambda fn: fn())
        self.worker = uuid.uuid4().hex
        self.host = socket.gethostname()
        self.pid = os.getpid()
        self.mine: dict[int, int] = {}  # trial number -> attempt
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _row(self, trial: int, attempt: int) -> dict[str, Any]:
        return {"study": self.study, "trial": trial, "worker": self.worker, "host": self.host,
                "pid": self.pid, "heartbeat": time.time(), "attempt": attempt, "done": False}

    def _execute(self, statement, first: bool = False):
        """``statement`` in a transaction of its own: its first row, or its row count."""
        def run():
            with self.engine.begin() as conn:
                result = conn.execute(statement)
                return result.first() if first else result.rowcount

        return self.retry(run)

    def _claim_row(self, trial: int):
        """The claims table's row of ``trial`` in this study, or None."""
        import sqlalchemy as sa

        t = _CLAIMS.table
        return self._execute(sa.select(t).where(t.c.study == self.study, t.c.trial == trial), first=True)

    def claim_new(self, trial: int) -> bool:
        """Claims an unclaimed trial: True for exactly one worker."""
        import sqlalchemy as sa

        try:
            self._execute(sa.insert(_CLAIMS.table).values(**self._row(trial, 0)))
        except sa.exc.IntegrityError:
            # Taken; by this worker itself where a lost connection hid its insert's commit
            # and the retried insert found the row.
            row = self._claim_row(trial)
            if row is None or row.worker != self.worker:
                return False
        self.mine[trial] = 0
        return True

    def take_over(self, trial: int) -> bool:
        """Takes a claimed, unfinished trial whose worker is gone: True for exactly one."""
        import sqlalchemy as sa

        t = _CLAIMS.table
        row = self._claim_row(trial)
        if row is None or row.done or not self._gone(row):
            return False
        new = self._row(trial, row.attempt + 1)
        changed = self._execute(sa.update(t).where(
            t.c.study == self.study, t.c.trial == trial, t.c.attempt == row.attempt,
            t.c.done.is_(False)).values(**new))
        if changed == 1:
            self.mine[trial] = new["attempt"]
            return True
        return False

    def _gone(self, row) -> bool:
        if row.host == self.host and row.pid != self.pid and not _alive(row.pid):
            return True
        return time.time() - row.heartbeat > self.stale_seconds

    def finish(self, trial: int) -> None:
        import sqlalchemy as sa

        t = _CLAIMS.table
        self._execute(sa.update(t).where(t.c.study == self.study, t.c.trial == trial,
                                         t.c.worker == self.worker).values(done=True))
        self.mine.pop(trial, None)

    def release(self) -> None:
        """Marks this worker's unfinished claims as given up: any worker takes them over at
        once (``take_over``), on this machine or another, without waiting ``stale_seconds``."""
        import sqlalchemy as sa

        self._stop.set()  # no heartbeat after this one
        if self._thread is not None:
            self._thread.join(timeout=30)
        t = _CLAIMS.table
        if self.mine:
            self._execute(sa.update(t).where(t.c.study == self.study, t.c.worker == self.worker,
                                             t.c.trial.in_(list(self.mine))).values(heartbeat=0.0))
        self.mine.clear()

    def beat(self) -> None:
        import sqlalchemy as sa

        t = _CLAIMS.table
        if not self.mine:
            return
        with contextlib.suppress(sa.exc.SQLAlchemyError), self.engine.begin() as conn:
            conn.execute(sa.update(t).where(t.c.study == self.study, t.c.worker == self.worker,
                                            t.c.trial.in_(list(self.mine))).values(heartbeat=time.time()))

    def __enter__(self) -> Claims:
        def loop():
            while not self._stop.wait(HEARTBEAT_SECONDS):
                self.beat()

        self._thread = threading.Thread(target=loop, name="sweep-heartbeat", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
