"""A sweep keeps its storage's password: never on a worker's command line, never in a
file, report or line it writes (PostgreSQL where a server is given).

Covers: ddpg_jax/sweep/children.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

pytest.importorskip("optuna")

from ddpg_jax.sweep.storage import PASSWORD_ENV, open_storage, resolve_url  # noqa: E402

PG_URL_ENV = "DDPG_JAX_TEST_POSTGRES_URL"


def _postgres() -> tuple[str, str]:
    """The test server's URL (without its password) and its password, or a skip."""
    base = os.environ.get(PG_URL_ENV)
    if not base or not os.environ.get(PASSWORD_ENV):
        if os.environ.get("DDPG_JAX_REQUIRE_POSTGRES"):
            pytest.fail(f"DDPG_JAX_REQUIRE_POSTGRES is set but {PG_URL_ENV} or {PASSWORD_ENV} is not")
        pytest.skip(f"no PostgreSQL server given: set {PG_URL_ENV}=postgresql://USER@HOST/DB "
                    f"and {PASSWORD_ENV}")
    pytest.importorskip("psycopg2")
    return base, os.environ[PASSWORD_ENV]


def _descendants(pid: int) -> list[int]:
    """Every living process below ``pid``, from /proc."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        parents.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        for child in parents.get(todo.pop(), []):
            out.append(child)
            todo.append(child)
    return out


def _cmdline(pid: int) -> bytes | None:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return None


HOST_SWEEP = 'total_steps = 200\nloop = "host"\nbatch_trials = 1\n'
HOST_BASE = "eval_every = 0\neval_episodes = 1\nlearning_starts = 64\nbatch_size = 32\nhidden_sizes = [32, 32]\n"


@pytest.mark.slow
@pytest.mark.parametrize("source", ["environment", "file"])
def test_workers_2_on_postgresql_keeps_the_password_off_every_command_line(tmp_path, source):
    base, password = _postgres()
    study = f"secret-{uuid.uuid4().hex[:8]}"
    path = tmp_path / "w.toml"
    path.write_text(f"[sweep]\n{HOST_SWEEP}\n[base]\n{HOST_BASE}\n[space]\n"
                    "actor_lr = [1e-4, 2e-4, 3e-4, 4e-4, 5e-4, 6e-4]\n")
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    extra: list[str] = []
    if source == "file":
        (tmp_path / "pw").write_text(password + "\n")
        extra = ["--storage-password-file", str(tmp_path / "pw")]
        env.pop(PASSWORD_ENV)
    log = tmp_path / "stderr.txt"
    with log.open("w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "ddpg_jax.cli", "sweep", str(path), "--dir", str(tmp_path / "out"),
             "--storage", base, "--study", study, "--workers", "2", "--no-progress", *extra],
            stdout=subprocess.DEVNULL, stderr=stderr, env=env)
        cmdlines: dict[int, bytes] = {}
        deadline = time.monotonic() + 600
        while proc.poll() is None:
            assert time.monotonic() < deadline
            for pid in _descendants(proc.pid):
                line = _cmdline(pid)
                if line:
                    cmdlines[pid] = line
            time.sleep(0.02)
    err = log.read_text()
    workers = [c for c in cmdlines.values() if b"sweep" in c]
    assert workers, cmdlines  # the second worker was seen
    for line in cmdlines.values():
        assert password.encode() not in line, line.replace(b"\0", b" ")
    assert proc.returncode == 0, err
    assert password not in err
    # Both processes trained trials (the claims table names each trial's worker).
    import sqlalchemy as sa

    engine = open_storage(resolve_url(base, tmp_path)).engine
    with engine.connect() as conn:
        pids = conn.execute(sa.text("SELECT DISTINCT pid FROM ddpg_jax_claims WHERE study = :s AND "
                                    "trial >= 0 AND done"), {"s": study}).scalars().all()
    assert len(pids) == 2, (pids, err)


# -- secrets in the URL's query string -------------------------------------------------------

@pytest.mark.parametrize("query", ["password=qs-secret", "sslpassword=qs-secret", "PASSWORD=qs-secret",
                                   "sslmode=require&password=qs-secret&password=qs-secret2",
                                   "access_token=qs-secret"])
def test_a_secret_in_the_query_string_is_refused_like_one_before_the_host(tmp_path, query):
    from ddpg_jax.sweep.storage import StorageError

    with pytest.raises(StorageError) as e:
        resolve_url(f"postgresql://me@db.example/sweeps?{query}", tmp_path)
    assert "qs-secret" not in str(e.value) and PASSWORD_ENV in str(e.value) and "secret" in str(e.value)


@pytest.mark.parametrize(("url", "shown"), [
    ("postgresql://me:hunter2@db/s", "postgresql://me:***@db/s"),
    ("postgresql://me@db/s?password=hunter2&sslmode=require", "postgresql://me@db/s?password=***&sslmode=require"),
    ("postgresql://me@db/s?sslpassword=hunter2&passfile=/home/me/.pgpass",
     "postgresql://me@db/s?passfile=%2Fhome%2Fme%2F.pgpass&sslpassword=***"),
    ("postgresql://me:hunter2@db/s?password=hunter2&password=hunter3", "postgresql://me:***@db/s?password=***"),
    ("me:hunter2@db", "?://…"),  # not a URL: nothing of it
    ("postgresql://me:hunter2@db:notaport/s", "postgresql://…"),
])
def test_redact_masks_every_secret_of_a_url(url, shown):
    from ddpg_jax.sweep.storage import redact, redact_text

    assert redact(url) == shown
    secrets = [w for w in ("hunter2", "hunter3") if w in url and "…" not in shown]  # a URL's own parts
    assert "hunter" not in redact_text(f"cannot connect to {url}: {' or '.join(secrets)} refused", url)


def test_the_cli_refuses_a_query_string_password_in_one_line_and_writes_nothing(tmp_path, capsys):
    from ddpg_jax.cli import main

    path = tmp_path / "s.toml"
    path.write_text(f"[sweep]\n{HOST_SWEEP}\n[base]\n{HOST_BASE}\n[space]\nactor_lr = [1e-4]\n")
    code = main(["sweep", str(path), "--storage", "postgresql://nobody@127.0.0.1:9/x?password=qs-secret",
                 "--dir", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "?password=" in err, err
    assert "qs-secret" not in err and not (tmp_path / "out").exists()


# -- report: its help and its password ---------------------------------------------------------

def test_report_help_shows_a_plain_percent_and_the_password_file_option(capsys):
    from ddpg_jax.cli import main

    with pytest.raises(SystemExit) as e:
        main(["report", "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "95% CI" in out and "%%" not in out and "--storage-password-file" in out


def test_report_takes_a_password_file(tmp_path, capsys):
    from ddpg_jax.cli import main

    (tmp_path / "pw").write_text("x\n")
    assert main(["report", str(tmp_path / "none"), "--storage-password-file", str(tmp_path / "pw")]) == 2
    err = capsys.readouterr().err
    assert "is not a sweep directory" in err, err  # the option itself is known


@pytest.mark.slow
def test_report_of_a_postgresql_sweep_takes_its_password_from_a_file_or_the_environment(
        tmp_path, monkeypatch, capsys):
    from ddpg_jax.cli import main

    base, password = _postgres()
    path = tmp_path / "one.toml"
    path.write_text(f"[sweep]\n{HOST_SWEEP}\n[base]\n{HOST_BASE}\n[space]\nactor_lr = [1e-4]\n")
    out, study = tmp_path / "out", f"report-{uuid.uuid4().hex[:8]}"
    assert main(["sweep", str(path), "--dir", str(out), "--storage", base, "--study", study,
                 "--no-progress", "--quiet"]) == 0
    monkeypatch.delenv(PASSWORD_ENV)
    capsys.readouterr()
    assert main(["report", str(out)]) == 2  # sweep.json's storage, and no password for it
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "needs a password" in err and "--storage-password-file" in err
    (tmp_path / "pw").write_text(password + "\n")
    assert main(["report", str(out), "--storage-password-file", str(tmp_path / "pw")]) == 0
    assert main(["report", str(out), "--storage", base, "--storage-password-file", str(tmp_path / "pw")]) == 0
    monkeypatch.setenv(PASSWORD_ENV, password)
    assert main(["report", str(out)]) == 0
    text = (out / "report" / "README.md").read_text()
    assert password not in text and ":***@" in text and "| complete |" in text
