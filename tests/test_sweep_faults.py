"""A sweep survives a short loss of its storage and stops in one line after a long one.

The outage is made by a TCP relay of the test's own in front of the PostgreSQL server:
stopping the relay cuts this sweep's connections and refuses new ones, and nobody else's.

Covers: ddpg_jax/sweep/retry.py
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest

pytest.importorskip("optuna")

from ddpg_jax.sweep.retry import RETRY_ENV, Retry, StorageUnavailable, retry_seconds  # noqa: E402
from ddpg_jax.sweep.storage import PASSWORD_ENV, open_storage, resolve_url  # noqa: E402

PG_URL_ENV = "DDPG_JAX_TEST_POSTGRES_URL"


def _lost():
    import sqlalchemy

    return sqlalchemy.exc.OperationalError("SELECT 1", {}, Exception("server closed the connection (pw-xyz)"))


def test_retry_rides_out_a_lost_connection_then_stops_in_one_line(monkeypatch):
    import optuna
    import sqlalchemy

    monkeypatch.setattr(time, "sleep", lambda s: None)
    url = "postgresql://me:pw-xyz@db.example:5433/s"
    calls = []

    def flaky():
        calls.append(1)
        if len(calls) < 3:
            raise _lost()
        return "ok"

    logged = []
    assert Retry(url, seconds=60, log=logged.append)(flaky) == "ok" and len(calls) == 3
    assert len(logged) == 1 and "db.example:5433" in logged[0] and "pw-xyz" not in logged[0]

    def wrapped():  # as Optuna's RDBStorage raises it
        raise optuna.exceptions.StorageInternalError("An exception is raised during the commit.") from _lost()

    with pytest.raises(StorageUnavailable) as e:
        Retry(url, seconds=0)(wrapped)
    text = str(e.value)
    assert "db.example:5433" in text and "me:***@" in text and "pw-xyz" not in text and "\n" not in text
    assert "server closed the connection" in text and RETRY_ENV in text and e.value.exit_code == 1

    def wrong():  # not the connection's fault: at once, as it is
        raise sqlalchemy.exc.IntegrityError("INSERT", {}, Exception("duplicate key"))

    with pytest.raises(sqlalchemy.exc.IntegrityError):
        Retry(url, seconds=60)(wrong)


def test_the_retry_window_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv(RETRY_ENV, "2.5")
    assert retry_seconds() == 2.5
    for bad in ("soon", "-1", "inf", "nan"):
        monkeypatch.setenv(RETRY_ENV, bad)
        with pytest.raises(ValueError, match=RETRY_ENV):
            retry_seconds()


def test_every_study_call_through_a_retrying_storage_rides_out_lost_connections(tmp_path, monkeypatch):
    import optuna
    import sqlalchemy
    from sqlalchemy import event

    from ddpg_jax.sweep.retry import retrying

    monkeypatch.setattr(time, "sleep", lambda s: None)
    url = f"sqlite:///{tmp_path / 'study.db'}"
    storage = retrying(open_storage(url), Retry(url, seconds=60))
    failures = [0]

    @event.listens_for(storage.engine, "before_cursor_execute")
    def lose(*args):  # the next statements fail as on a dropped connection
        if failures[0]:
            failures[0] -= 1
            raise _lost()

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(storage=storage, study_name="s")
    calls = [lambda: study.enqueue_trial({"x": 1.0}), study.get_trials, study.ask, lambda: study.tell(0, 1.0),
             lambda: study.best_trial, lambda: study.set_user_attr("a", 1), lambda: study.user_attrs]
    for call in calls:
        failures[0] = 2
        call()
        assert failures[0] == 0
    failures[0] = 1  # the same storage without retries: the error goes through
    plain = optuna.load_study(storage=open_storage(url), study_name="s")
    event.listen(plain._storage._backend.engine, "before_cursor_execute", lose)
    with pytest.raises((sqlalchemy.exc.OperationalError, optuna.exceptions.StorageInternalError)):
        plain.get_trials()


class _Clock:
    """``time`` for ``retry``: each sleep moves the clock on, so a window runs out at once."""

    def __init__(self):
        self.now = 0.0

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


def test_a_storage_call_inside_another_fails_through_and_the_outer_one_retries(monkeypatch):
    import sqlalchemy

    from ddpg_jax.sweep import retry as retry_module

    monkeypatch.setattr(retry_module, "time", _Clock())
    retry = Retry("sqlite:///s.db", seconds=60)
    calls = {"outer": 0, "inner": 0}

    class Session:  # as SQLAlchemy's: a connection lost inside it leaves it unusable
        broken = False

    @retry.wrap
    def inner(session):  # Optuna builds each trial inside the session of the query that read it
        calls["inner"] += 1
        if session.broken:
            raise sqlalchemy.exc.PendingRollbackError("Can't reconnect until invalid transaction is rolled back")
        if calls["inner"] == 1:
            session.broken = True
            raise _lost()
        return "trial"

    @retry.wrap
    def outer():  # a session of its own on each call
        calls["outer"] += 1
        return inner(Session())

    assert outer() == "trial"
    assert calls == {"outer": 2, "inner": 2}, "the inner call retried on its broken session"
    calls.update(outer=0, inner=0)  # the next call is an outermost one again
    assert outer() == "trial" and calls == {"outer": 2, "inner": 2}


def test_a_tell_whose_reply_was_lost_is_not_told_twice(tmp_path, monkeypatch):
    import types

    import optuna
    from optuna.trial import TrialState

    from ddpg_jax.sweep.retry import retrying
    from ddpg_jax.sweep.worker import Worker

    monkeypatch.setattr(time, "sleep", lambda s: None)
    url = f"sqlite:///{tmp_path / 'study.db'}"
    storage = open_storage(url)
    stored, lose = storage.set_trial_state_values, [0]

    def set_then_lose(self, *args, **kwargs):  # the commit lands; its reply does not
        done = stored(*args, **kwargs)
        if lose[0]:
            lose[0] -= 1
            raise _lost()
        return done

    storage.set_trial_state_values = types.MethodType(set_then_lose, storage)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(storage=retrying(storage, Retry(url, seconds=60)), study_name="s")
    worker = types.SimpleNamespace(study=study)
    for value, state in ((1.5, None), (None, TrialState.FAIL)):
        trial, lose[0] = study.ask(), 1
        Worker._tell(worker, trial, value, state=state)
        assert lose[0] == 0
        kept = optuna.load_study(storage=open_storage(url), study_name="s").trials[trial.number]
        assert kept.state == (state or TrialState.COMPLETE) and kept.value == value
    trial = study.ask()  # finished by another with another value: a conflict, not a lost reply
    open_storage(url).set_trial_state_values(trial._trial_id, TrialState.COMPLETE, [9.0])
    with pytest.raises((optuna.exceptions.UpdateFinishedTrialError, ValueError, RuntimeError)):
        Worker._tell(worker, trial, 1.5)


def test_a_claim_whose_reply_was_lost_is_still_this_workers(tmp_path, monkeypatch):
    from ddpg_jax.sweep.storage import Claims

    monkeypatch.setattr(time, "sleep", lambda s: None)
    url = f"sqlite:///{tmp_path / 'study.db'}"
    storage, lose = open_storage(url), [0]
    retry = Retry(url, seconds=60)

    def lossy(fn):  # each statement commits; the first reply is lost
        def run():
            out = fn()
            if lose[0]:
                lose[0] -= 1
                raise _lost()
            return out

        return retry(run)

    a, b = Claims(storage, "s", retry=lossy), Claims(storage, "s", retry=lossy)
    lose[0] = 1
    assert a.claim_new(0) and a.mine == {0: 0} and lose[0] == 0, "its own landed claim was refused"
    lose[0] = 1
    assert not b.claim_new(0) and b.mine == {}, "another worker's claim was taken"


class Relay:
    """A TCP relay on a loopback port to ``upstream``; ``stop`` cuts every connection."""

    def __init__(self, upstream: tuple[str, int]):
        self.upstream, self.port, self.sockets = upstream, 0, []
        self.running = threading.Event()

    def start(self) -> None:
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", self.port))
        self.port = self.server.getsockname()[1]
        self.server.listen()
        self.server.settimeout(0.1)
        self.running.set()
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while self.running.is_set():
            try:
                client, _ = self.server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            up = socket.create_connection(self.upstream)
            self.sockets += [client, up]
            for a, b in ((client, up), (up, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(a: socket.socket, b: socket.socket) -> None:
        try:
            while data := a.recv(65536):
                b.sendall(data)
        except OSError:
            pass

    def stop(self) -> None:
        self.running.clear()
        self.server.close()
        for s in self.sockets:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        self.sockets = []


@pytest.fixture
def relay():
    from sqlalchemy.engine import make_url

    base = os.environ.get(PG_URL_ENV)
    if not base:
        pytest.skip(f"no PostgreSQL server given: set {PG_URL_ENV} (and {PASSWORD_ENV})")
    pytest.importorskip("psycopg2")
    u = make_url(base)
    r = Relay((u.host or "127.0.0.1", u.port or 5432))
    r.start()
    r.url = u.set(host="127.0.0.1", port=r.port).render_as_string(hide_password=False)
    r.base = base
    yield r
    r.stop()


SWEEP = ('[sweep]\ntotal_steps = 200\nloop = "host"\nbatch_trials = 1\n[base]\neval_every = 0\n'
         "eval_episodes = 1\nlearning_starts = 64\nbatch_size = 32\nhidden_sizes = [32, 32]\n"
         "[space]\nactor_lr = [1e-4, 2e-4, 3e-4, 4e-4]\n")


def _start(tmp_path: Path, url: str, study: str, window: float, log: Path) -> subprocess.Popen:
    (tmp_path / "s.toml").write_text(SWEEP)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", RETRY_ENV: str(window)}
    with log.open("w") as f:
        return subprocess.Popen([sys.executable, "-m", "ddpg_jax.cli", "sweep", str(tmp_path / "s.toml"),
                                 "--dir", str(tmp_path / "out"), "--storage", url, "--study", study,
                                 "--no-progress"], stdout=subprocess.DEVNULL, stderr=f, env=env)


def _wait(predicate, proc: subprocess.Popen, log: Path, seconds: float = 300) -> None:
    deadline = time.monotonic() + seconds
    while not predicate():
        assert proc.poll() is None, log.read_text()
        assert time.monotonic() < deadline, log.read_text()
        time.sleep(0.1)


def _states(relay, study: str) -> list[str]:
    import optuna

    s = optuna.load_study(study_name=study, storage=open_storage(resolve_url(relay.base, "/tmp")))
    return [t.state.name for t in s.get_trials()]


@pytest.mark.slow
def test_a_short_outage_of_postgresql_is_ridden_out_and_every_trial_finishes(tmp_path, relay):
    study, log = f"outage-{uuid.uuid4().hex[:8]}", tmp_path / "stderr.txt"
    proc = _start(tmp_path, relay.url, study, 120, log)
    _wait((tmp_path / "out/trials/trial-0000/trial.json").exists, proc, log)
    relay.stop()
    _wait(lambda: "lost the sweep storage" in log.read_text(), proc, log, 120)
    time.sleep(2)
    relay.start()
    assert proc.wait(timeout=300) == 0, log.read_text()
    err = log.read_text()
    assert "Traceback" not in err and os.environ.get(PASSWORD_ENV, "\0") not in err, err
    assert _states(relay, study) == ["COMPLETE"] * 4


@pytest.mark.slow
def test_a_long_outage_stops_the_worker_in_one_line_and_a_rerun_finishes(tmp_path, relay):
    study, log = f"outage-{uuid.uuid4().hex[:8]}", tmp_path / "stderr.txt"
    proc = _start(tmp_path, relay.url, study, 3, log)
    _wait((tmp_path / "out/trials/trial-0000/trial.json").exists, proc, log)
    relay.stop()
    t0 = time.monotonic()
    assert proc.wait(timeout=120) == 1, log.read_text()
    err = log.read_text()
    last = err.strip().splitlines()[-1]
    assert "Traceback" not in err and os.environ.get(PASSWORD_ENV, "\0") not in err, err
    assert last.startswith("ddpg-jax sweep: error: the sweep storage ") and f"127.0.0.1:{relay.port}" in last
    assert "stayed unreachable for 3 s" in last and "rerun the same command" in last, last
    assert time.monotonic() - t0 < 60  # bounded: the window, plus the trial in progress
    relay.start()  # nothing was lost: the same command finishes every trial
    again = _start(tmp_path, relay.url, study, 3, tmp_path / "again.txt")
    assert again.wait(timeout=300) == 0, (tmp_path / "again.txt").read_text()
    assert _states(relay, study) == ["COMPLETE"] * 4
