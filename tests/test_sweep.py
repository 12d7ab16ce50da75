"""Sweeps: the sweep file's checks, the storage URL's password, exactly-once trials across
worker processes (SQLite, and PostgreSQL where a server is given), a killed worker, a
failing trial, and a small sweep end to end with its report.

Covers: ddpg_jax/cli/sweep.py, ddpg_jax/sweep/report.py, ddpg_jax/sweep/spec.py
Covers: ddpg_jax/sweep/storage.py, ddpg_jax/sweep/study.py, ddpg_jax/sweep/worker.py
Covers: ddpg_jax/sweep/layout.py
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

pytest.importorskip("optuna")

from ddpg_jax.cli import main  # noqa: E402
from ddpg_jax.sweep.spec import SweepFileError, load_spec  # noqa: E402
from ddpg_jax.sweep.storage import PASSWORD_ENV, StorageError, open_storage, redact, resolve_url  # noqa: E402

PG_URL_ENV = "DDPG_JAX_TEST_POSTGRES_URL"


def sweep_file(path: Path, sweep: str, space: str = "actor_lr = [1e-4, 3e-4]\n", base: str = "") -> Path:
    path.write_text(f"[sweep]\n{sweep}\n[base]\n{base}\n[space]\n{space}")
    return path


# -- the sweep file ---------------------------------------------------------------------

BAD = [
    ("total_steps = 100\nbogus = 1\n", "", "[sweep].bogus", "unknown key"),
    ("total_steps = 100\n", "actor_lr = [1e-4]\nnot_a_field = [1]\n", "[space].not_a_field", "not a config field"),
    ("total_steps = 100\n", "", "[space]", "is empty"),
    ("total_steps = 100\n", "actor_lr = []\n", "[space].actor_lr", "empty list"),
    ('total_steps = "100"\n', None, "[sweep].total_steps", "wrong type"),
    ("total_steps = -5\n", None, "[sweep].total_steps", "positive integer"),
    ('total_steps = 100\nmetric = "best_ever"\n', None, "[sweep].metric", "unknown; allowed: final_return, auc"),
    ('total_steps = 100\nsampler = "bayes"\n', None, "[sweep].sampler", "allowed: grid, random, tpe"),
    ("total_steps = 100\n", "actor_lr = { uniform = [1e-3, 1e-4] }\n", "[space].actor_lr", "grid sweep takes lists"),
    ('total_steps = 100\nsampler = "random"\ntrials = 3\n', "actor_lr = { uniform = [1e-3, 1e-4] }\n",
     "[space].actor_lr", "low < high"),
    ('total_steps = 100\nsampler = "random"\n', None, "[sweep].trials", "is required"),
    ("total_steps = 100\n", "actor_lr = [-1.0]\n", "[space].actor_lr", "actor_lr=-1.0 is invalid"),
    ('total_steps = 100\nseeds = "3-1"\n', None, "[sweep].seeds", "invalid"),
    ("total_steps = 100\nseeds = [0, 1, 0]\n", None, "[sweep].seeds", "names seed 0 twice; allowed: each seed once"),
    ('total_steps = 100\nseeds = "0-2,1"\n', None, "[sweep].seeds", "twice"),
]


@pytest.mark.parametrize(("sweep", "space", "key", "reason"), BAD)
def test_bad_sweep_files_are_refused_naming_the_file_and_key(tmp_path, sweep, space, key, reason):
    path = sweep_file(tmp_path / "bad.toml", sweep, *(() if space is None else (space,)))
    with pytest.raises(SweepFileError) as e:
        load_spec(path)
    assert str(path) in str(e.value) and key in str(e.value) and reason in str(e.value), str(e.value)


def test_the_cli_refuses_a_bad_sweep_file_in_one_line_before_anything_runs(tmp_path, capsys):
    path = sweep_file(tmp_path / "bad.toml", 'total_steps = 100\nmetric = "best_ever"\n')
    assert main(["sweep", str(path), "--dir", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "[sweep].metric" in err and str(path) in err
    assert not (tmp_path / "out").exists()


def test_a_good_sweep_file_gives_its_grid_and_configs(tmp_path):
    spec = load_spec(sweep_file(tmp_path / "s.toml", 'total_steps = 500\nseeds = "0-1"\n',
                                "actor_lr = [1e-4, 3e-4]\nbatch_size = [64, 128]\n", "eval_every = 250\n"))
    assert spec.trials == 4 and spec.seeds == (0, 1) and spec.name == "s"
    assert spec.grid()[1] == {"actor_lr": 1e-4, "batch_size": 128}
    config = spec.config(spec.grid()[3], 1)
    assert (config.actor_lr, config.batch_size, config.seed, config.total_steps, config.eval_every) == (3e-4, 128, 1, 500, 250)


# -- the storage URL ----------------------------------------------------------------------

def test_a_password_in_the_url_is_refused_and_the_environment_one_is_used(tmp_path, monkeypatch):
    with pytest.raises(StorageError) as e:
        resolve_url("postgresql://me:hunter2@db.example/sweeps", tmp_path)
    assert "hunter2" not in str(e.value) and PASSWORD_ENV in str(e.value)
    monkeypatch.setenv(PASSWORD_ENV, "s3cret")
    url = resolve_url("postgresql://me@db.example/sweeps", tmp_path)
    assert "s3cret" in url and "s3cret" not in redact(url)
    (tmp_path / "pw").write_text("fromfile\n")
    assert ":fromfile@" in resolve_url("postgresql://me@db.example/sweeps", tmp_path, tmp_path / "pw")
    assert resolve_url(None, tmp_path) == f"sqlite:///{tmp_path.resolve() / 'study.db'}"


def test_an_unreachable_storage_is_one_line_naming_the_host_and_never_the_password(tmp_path, monkeypatch):
    pytest.importorskip("psycopg2")
    monkeypatch.setenv(PASSWORD_ENV, "pw-that-must-not-show")
    url = resolve_url("postgresql://nobody@127.0.0.1:9/nothing", tmp_path)
    with pytest.raises(StorageError) as e:
        open_storage(url, attempts=1)
    text = str(e.value)
    assert "127.0.0.1:9" in text and "pw-that-must-not-show" not in text and "\n" not in text
    spec = sweep_file(tmp_path / "s.toml", "total_steps = 100\n")
    assert main(["sweep", str(spec), "--storage", "postgresql://nobody@127.0.0.1:9/nothing",
                 "--dir", str(tmp_path / "never")]) == 2
    assert not (tmp_path / "never").exists()  # nothing written


# -- workers ------------------------------------------------------------------------------

def _cli(*args: str, **kw) -> subprocess.Popen:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", **kw.pop("env", {})}
    return subprocess.Popen([sys.executable, "-m", "ddpg_jax.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, **kw)


def _trained(stderr: str) -> list[int]:
    """The trial numbers a worker trained, from its 'training trials ...' lines."""
    out = []
    for line in stderr.splitlines():
        if "training trials " in line:
            out += [int(n) for n in line.split("training trials ")[1].split(" (")[0].split(", ")]
    return out


def _study(url: str, name: str):
    import optuna

    return optuna.load_study(study_name=name, storage=open_storage(url))


HOST_SWEEP = 'total_steps = 200\nloop = "host"\nbatch_trials = 1\n'
HOST_BASE = "eval_every = 0\neval_episodes = 1\nlearning_starts = 64\nbatch_size = 32\nhidden_sizes = [32, 32]\n"


def _two_workers(tmp_path: Path, extra: list[str], env: dict | None = None, trials: int = 6):
    values = ", ".join(f"{(i + 1) * 1e-4:g}" for i in range(trials))
    path = sweep_file(tmp_path / "grid.toml", HOST_SWEEP, f"actor_lr = [{values}]\n", HOST_BASE)
    workers = [_cli("sweep", str(path), "--dir", str(tmp_path / "out"), "--no-progress", *extra,
                    env=env or {}) for _ in range(2)]
    outs = [w.communicate(timeout=600) for w in workers]
    for w, (_, err) in zip(workers, outs, strict=True):
        assert w.returncode == 0, err
    return path, [_trained(err) for _, err in outs], outs


def _exactly_once(trained: list[list[int]], study, trials: int) -> None:
    from optuna.trial import TrialState

    assert sorted(trained[0] + trained[1]) == list(range(trials)), trained
    got = study.get_trials()
    assert len(got) == trials and all(t.state == TrialState.COMPLETE for t in got)


@pytest.mark.slow
def test_auto_trains_on_the_device_exactly_the_configs_with_a_jax_environment():
    from ddpg_jax.config import Config
    from ddpg_jax.envs import JAX_ENVS
    from ddpg_jax.sweep.worker import _on_device

    assert _on_device(Config()) and _on_device(Config(env_id="MountainCarContinuous-v0"))
    assert _on_device(Config(pixels=True))  # Pendulum's frames are drawn in JAX
    assert not _on_device(Config(env_id="BipedalWalker-v3"))
    assert not _on_device(Config(env_id="MountainCarContinuous-v0", pixels=True))  # no JAX frames
    assert _on_device(Config(env_id="HalfCheetah-v5")) == ("HalfCheetah-v5" in JAX_ENVS)


@pytest.mark.slow
def test_two_workers_on_sqlite_finish_every_trial_exactly_once(tmp_path):
    _, trained, _ = _two_workers(tmp_path, [])
    _exactly_once(trained, _study(f"sqlite:///{tmp_path / 'out' / 'study.db'}", "grid"), 6)


@pytest.mark.slow
def test_two_workers_on_postgresql_finish_every_trial_exactly_once(tmp_path):
    base = os.environ.get(PG_URL_ENV)
    if not base:
        if os.environ.get("DDPG_JAX_REQUIRE_POSTGRES"):
            pytest.fail(f"DDPG_JAX_REQUIRE_POSTGRES is set but {PG_URL_ENV} is not")
        pytest.skip(f"no PostgreSQL server given: set {PG_URL_ENV}=postgresql://USER@HOST/DB "
                    f"(and {PASSWORD_ENV}); .ci/run starts one")
    pytest.importorskip("psycopg2")
    password = os.environ.get(PASSWORD_ENV, "")
    study = f"grid-{uuid.uuid4().hex[:8]}"
    _, trained, outs = _two_workers(tmp_path, ["--storage", base, "--study", study])
    _exactly_once(trained, _study(resolve_url(base, tmp_path), study), 6)
    assert main(["report", str(tmp_path / "out"), "--storage", base]) == 0
    if password:  # nowhere in the sweep's files or the workers' output
        for f in (tmp_path / "out").rglob("*"):
            if f.is_file():
                assert password.encode() not in f.read_bytes(), f
        assert all(password not in o + e for o, e in outs)


@pytest.mark.slow
def test_workers_2_starts_a_second_process_and_each_trial_runs_once(tmp_path):
    path = sweep_file(tmp_path / "w.toml", HOST_SWEEP, "actor_lr = [1e-4, 2e-4, 3e-4, 4e-4]\n", HOST_BASE)
    proc = _cli("sweep", str(path), "--dir", str(tmp_path / "out"), "--no-progress", "--workers", "2")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    trained = _trained(err)  # the second worker writes to the same stderr
    assert sorted(trained) == [0, 1, 2, 3], err
    study = _study(f"sqlite:///{tmp_path / 'out' / 'study.db'}", "w")
    assert all(t.value is not None for t in study.get_trials()) and len(study.get_trials()) == 4


def _hashes(directory: Path) -> dict[str, str]:
    return {str(f.relative_to(directory)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(directory.rglob("*")) if f.is_file()}


@pytest.mark.slow
def test_a_killed_worker_is_taken_over_and_finished_trials_stay_byte_identical(tmp_path):
    path = sweep_file(tmp_path / "k.toml", HOST_SWEEP.replace("200", "1500"),
                      "actor_lr = [1e-4, 2e-4, 3e-4]\n", HOST_BASE.replace("eval_every = 0", "eval_every = 500"))
    out = tmp_path / "out"
    worker = _cli("sweep", str(path), "--dir", str(out), "--no-progress")
    deadline = time.monotonic() + 300
    second = out / "trials" / "trial-0001" / "seed0" / "metrics.jsonl"
    while not ((out / "trials" / "trial-0000" / "trial.json").exists() and second.exists()):
        assert worker.poll() is None and time.monotonic() < deadline, worker.communicate()[1]
        time.sleep(0.2)
    worker.send_signal(signal.SIGKILL)
    worker.wait()
    before = _hashes(out / "trials" / "trial-0000")
    again = _cli("sweep", str(path), "--dir", str(out), "--no-progress")
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0, err
    assert _trained(err) == [1, 2]  # trial 0 is never run again
    assert _hashes(out / "trials" / "trial-0000") == before
    study = _study(f"sqlite:///{out / 'study.db'}", "k")
    assert sorted(t.number for t in study.get_trials() if t.value is not None) == [0, 1, 2]


# Two segments of 1000 steps per batch, at the default network sizes: the second (the
# batch's last) is long enough for the test to signal the worker inside it.
DEVICE_SWEEP = 'total_steps = 2000\nloop = "device"\nbatch_trials = 2\nseeds = "0"\n'
DEVICE_BASE = "eval_every = 0\ncheckpoint_every = 1000\neval_episodes = 1\n"


@pytest.mark.slow
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_in_a_batchs_last_segment_stops_the_sweep_and_a_rerun_finishes(tmp_path, signum):
    # One batch of two trials: the rerun finishes the batch the signal stopped (a sweep that
    # goes on to untouched trials after a stop is the killed-worker test's).
    path = sweep_file(tmp_path / "g.toml", DEVICE_SWEEP, "actor_lr = [1e-4, 2e-4]\n", DEVICE_BASE)
    out = tmp_path / "out"
    # SIGINT as from a terminal, even where this test runs with it ignored (a background job).
    worker = _cli("sweep", str(path), "--dir", str(out), "--no-progress",
                  preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    # Both runs' checkpoints are saved after the first segment, then the last one starts.
    saved = [out / "trials" / f"trial-{t:04d}" / "seed0" / "checkpoints" / "step-0000001000.npz"
             for t in (0, 1)]
    deadline = time.monotonic() + 300
    while not all(f.exists() for f in saved):
        assert worker.poll() is None and time.monotonic() < deadline, worker.communicate()[1]
        time.sleep(0.02)
    time.sleep(0.5)  # past the check after the saves, well inside the last segment
    worker.send_signal(signum)
    sent = time.monotonic()
    _, err = worker.communicate(timeout=300)
    assert worker.returncode == 128 + signum, err
    assert time.monotonic() - sent < 60, err
    assert _trained(err) == [0, 1] and "SIGTERM at step 2000" in err.replace("SIGINT", "SIGTERM"), err
    assert f"continue with the same command: ddpg-jax sweep {path} --dir {out} --no-progress" in err, err
    assert not (out / "trials" / "trial-0000" / "trial.json").exists()
    if signum == signal.SIGINT:
        return
    again = _cli("sweep", str(path), "--dir", str(out), "--no-progress")
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0, err
    assert sorted(_trained(err)) == [0, 1], err  # the stopped batch, once
    study = _study(f"sqlite:///{out / 'study.db'}", "g")
    assert sorted(t.number for t in study.get_trials() if t.value is not None) == [0, 1]


@pytest.mark.slow
def test_a_trial_that_raises_is_recorded_as_failed_and_the_sweep_goes_on(tmp_path, capsys):
    # A buffer of 10^9 transitions passes the config's checks but not the memory check.
    path = sweep_file(tmp_path / "f.toml", HOST_SWEEP, "buffer_size = [1000, 1000000000]\n", HOST_BASE)
    assert main(["sweep", str(path), "--dir", str(tmp_path / "out"), "--no-progress"]) == 0
    assert "1 trials complete, 1 failed" in capsys.readouterr().out
    failed = json.loads((tmp_path / "out" / "trials" / "trial-0001" / "trial.json").read_text())
    assert failed["status"] == "failed" and "buffer_size" in failed["error"]
    assert main(["report", str(tmp_path / "out")]) == 0
    text = (tmp_path / "out" / "report" / "README.md").read_text()
    assert "| 1 | 1000000000 |" in text and "fail" in text


@pytest.mark.slow
def test_a_small_sweep_runs_end_to_end_on_the_device_with_its_report(tmp_path, capsys):
    path = sweep_file(tmp_path / "small.toml", 'total_steps = 2000\nseeds = "0-1"\nbatch_trials = 4\n',
                      "actor_lr = [1e-4, 3e-4]\ncritic_lr = [1e-3, 3e-4]\n",
                      "eval_every = 1000\neval_episodes = 2\nhidden_sizes = [32, 32]\nbatch_size = 32\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--dir", str(out), "--no-progress"]) == 0
    assert "4 trials complete, 0 failed" in capsys.readouterr().out
    for trial in range(4):
        summary = json.loads((out / "trials" / f"trial-{trial:04d}" / "trial.json").read_text())
        assert summary["status"] == "complete" and len(summary["per_seed"]) == 2
        assert summary["batch"]["loop"] == "device" and summary["batch"]["runs"] == 8
        for seed in (0, 1):
            run = out / "trials" / f"trial-{trial:04d}" / f"seed{seed}"
            for name in ("config.json", "metrics.jsonl", "eval.json", "rewards.png"):
                assert (run / name).exists(), run / name
            assert json.loads((run / "eval.json").read_text())["mean_return"] == summary["per_seed"][seed]
    study = _study(f"sqlite:///{out / 'study.db'}", "small")
    assert len(study.get_trials()) == 4
    assert main(["report", str(out)]) == 0
    report = out / "report"
    text = (report / "README.md").read_text()
    assert (report / "curves.png").stat().st_size > 0 and (report / "params.png").stat().st_size > 0
    assert text.count("| complete |") == 4 and "95% CI" in text and "env steps/s" in text
    # A rerun finds nothing left to do and changes no file.
    before = _hashes(out / "trials")
    assert main(["sweep", str(path), "--dir", str(out), "--no-progress"]) == 0
    assert _hashes(out / "trials") == before


def test_report_ranks_match_scipy_with_ties():
    import numpy as np
    from scipy.stats import rankdata, spearmanr

    from ddpg_jax.sweep.report import _ranks

    x = np.array([3.0, 1.0, 3.0, 2.0, 5.0, 1.0])
    assert np.allclose(_ranks(x), rankdata(x) - 1)
    y = np.array([0.1, 0.5, 0.2, 0.9, 0.3, 0.4])
    assert np.corrcoef(_ranks(x), _ranks(y))[0, 1] == pytest.approx(spearmanr(x, y).statistic)
