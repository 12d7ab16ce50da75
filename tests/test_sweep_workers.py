"""The bookkeeping between a sweep's worker processes: waiting for the child workers while
a signal comes, and handing claims back so another worker takes them over at once."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("optuna")

from ddpg_jax.sweep.children import wait_for  # noqa: E402
from ddpg_jax.sweep.storage import Claims, open_storage  # noqa: E402

# A child that exits 143 on SIGTERM (as a sweep worker does) after saying it is ready.
CHILD = ("import signal, sys, time\n"
         "signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))\n"
         "print('ready', flush=True)\n"
         "time.sleep(60)\n")


def _child(code: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def test_a_signal_while_waiting_is_handed_to_the_running_children_and_reported():
    running = [_child(CHILD), _child(CHILD)]
    done = subprocess.Popen([sys.executable, "-c", "print('ready', flush=True)"], stdout=subprocess.PIPE)
    done.wait()
    before = signal.getsignal(signal.SIGTERM)
    threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM)).start()
    t0 = time.monotonic()
    codes, signum = wait_for([*running, done])
    assert signum == signal.SIGTERM and codes == [143, 143, 0]
    assert time.monotonic() - t0 < 30, "the children were not told: they slept their 60 s"
    assert signal.getsignal(signal.SIGTERM) is before, "the caller's handler was not put back"


def test_no_signal_no_children():
    assert wait_for([]) == ([], 0)
    p = subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])
    assert wait_for([p]) == ([3], 0)


def test_released_claims_are_taken_over_at_once_and_finished_ones_never(tmp_path):
    storage = open_storage(f"sqlite:///{tmp_path / 'study.db'}")
    a = Claims(storage, "s", stale_seconds=3600)
    b = Claims(storage, "s", stale_seconds=3600)
    assert a.claim_new(0) and a.claim_new(1) and not b.claim_new(0)
    a.finish(1)
    assert not b.take_over(0), "a live worker's claim (fresh heartbeat, this pid) was taken"
    a.release()
    assert a.mine == {}
    assert b.take_over(0) and b.mine == {0: 1}, "a released claim was not free at once"
    assert not b.take_over(1), "a finished trial was taken over"
    assert not Claims(storage, "s", stale_seconds=3600).take_over(0), "b's new claim was taken"


def test_a_session_broken_by_a_lost_connection_is_retried_and_other_errors_are_not():
    import optuna
    import sqlalchemy

    from ddpg_jax.sweep.retry import transient

    def wrapped(inner):  # as Optuna raises it from a failed session
        try:
            try:
                raise inner
            except Exception as e:
                raise optuna.exceptions.StorageInternalError("An exception is raised during the commit") from e
        except optuna.exceptions.StorageInternalError as outer:
            return outer

    assert transient(wrapped(sqlalchemy.exc.PendingRollbackError("Can't reconnect until invalid transaction is rolled back")))
    assert transient(wrapped(sqlalchemy.exc.OperationalError("SELECT 1", {}, Exception("server closed the connection"))))
    assert not transient(wrapped(sqlalchemy.exc.IntegrityError("INSERT", {}, Exception("duplicate key"))))
    assert not transient(ValueError("no storage error"))
