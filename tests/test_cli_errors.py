"""Hostile arguments and operating-system errors at the CLI: each ends with one line on
stderr that names what is wrong (the path and the operation for an OSError), a non-zero
exit, and no traceback; output paths are checked before the work starts.

A read-only file system is simulated (the tests may run as root, for whom permissions
do not apply): ``os.open`` with a write flag and ``os.mkdir`` fail with ``EROFS`` below
one directory.

Covers: ddpg_jax/run_evaluation.py
"""

import errno
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

import ddpg_jax.evaluation
from ddpg_jax.checkpoint import list_checkpoints
from ddpg_jax.cli import main
from ddpg_jax.config import MAX_EVAL_EPISODES, Config
from ddpg_jax.loop import train

CONFIG = Config(total_steps=400, hidden_sizes=(16, 16), buffer_size=1000, batch_size=16,
                learning_starts=32, eval_every=200, eval_episodes=1, log_every=100,
                checkpoint_every=200)
FLAGS = ["--total-steps", "400", "--hidden-sizes", "16", "16", "--buffer-size", "1000",
         "--batch-size", "16", "--learning-starts", "32", "--eval-every", "200",
         "--eval-episodes", "1", "--no-progress"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    train(CONFIG, run_dir, quiet=True, progress=False)
    return run_dir


@pytest.fixture
def run(finished, tmp_path) -> Path:
    run_dir = tmp_path / "run"
    shutil.copytree(finished, run_dir)
    return run_dir


def _files(run_dir: Path) -> dict[str, bytes]:
    return {str(p.relative_to(run_dir)): p.read_bytes() for p in sorted(run_dir.rglob("*"))
            if p.is_file() and p.name != ".lock"}


def _one_line(capsys, command: str) -> str:
    out = capsys.readouterr()
    lines = out.err.strip().splitlines()
    assert len(lines) == 1, out.err
    assert lines[0].startswith(f"ddpg-jax {command}: error: "), lines[0]
    assert "usage:" not in out.err and "Traceback" not in out.err
    return lines[0]


def _read_only(monkeypatch, root: Path) -> None:
    real_open, real_mkdir = os.open, os.mkdir
    writes = os.O_WRONLY | os.O_RDWR | os.O_CREAT

    def below(path) -> bool:
        return Path(os.path.abspath(path)).is_relative_to(root)

    def ro_open(path, flags, *args, **kw):
        if flags & writes and below(path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args, **kw)

    def ro_mkdir(path, *args, **kw):
        if below(path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_mkdir(path, *args, **kw)

    monkeypatch.setattr(os, "open", ro_open)
    monkeypatch.setattr(os, "mkdir", ro_mkdir)


def test_run_dir_under_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    assert main(["train", "--run-dir", str(tmp_path / "file" / "run"), *FLAGS]) == 1
    line = _one_line(capsys, "train")
    assert f"cannot create the directory {str(tmp_path / 'file' / 'run')!r}: Not a directory" in line


def test_read_only_file_system(run, tmp_path, capsys, monkeypatch):
    before = _files(run)
    _read_only(monkeypatch, tmp_path)
    assert main(["train", "--run-dir", str(tmp_path / "new"), *FLAGS]) == 1
    assert "Read-only file system" in _one_line(capsys, "train")
    assert main(["train", "--resume", str(run), "--total-steps", "600", "--no-progress"]) == 1
    line = _one_line(capsys, "train")
    assert f"cannot lock {str(run / '.lock')!r}: Read-only file system" in line
    assert main(["plot", str(run), "--out", str(tmp_path / "out" / "p.png")]) == 1
    assert "Read-only file system" in _one_line(capsys, "plot")
    assert main(["evaluate", str(run), "--video", str(tmp_path / "v.gif")]) == 1
    line = _one_line(capsys, "evaluate")
    assert f"cannot write {str(tmp_path / 'v.gif')!r}: Read-only file system" in line
    monkeypatch.undo()
    assert _files(run) == before


def test_output_paths_are_checked_before_the_work(run, tmp_path, capsys, monkeypatch):
    def never(*args, **kw):
        raise AssertionError("the evaluation ran before the output path was checked")

    monkeypatch.setattr(ddpg_jax.evaluation, "evaluate", never)
    (tmp_path / "file").write_text("x")
    for argv, command in (
        (["evaluate", str(run), "--video", str(tmp_path / "file" / "v.gif")], "evaluate"),
        (["evaluate", str(run), "--video", str(tmp_path / "v.avi")], "evaluate"),
        (["plot", str(run), "--out", str(tmp_path / "file" / "p.png")], "plot"),
        (["plot", str(run), "--out", str(tmp_path / "p.xyz")], "plot"),
    ):
        assert main(argv) != 0
        line = _one_line(capsys, command)
        assert str(tmp_path) in line, line


@pytest.mark.parametrize("args, says", [
    (["--eval-seed", "-5"], "eval_seed=-5 is invalid; allowed: an integer in [0, 4294967295]"),
    (["--episodes", "100000000"], f"episodes=100000000 is invalid; allowed: an integer in [1, {MAX_EVAL_EPISODES}]"),
    (["--episodes", "0"], "episodes=0 is invalid"),
    (["--episodes", "x"], "argument --episodes: invalid int value: 'x'"),
    (["--no-such-flag"], "unrecognized arguments: --no-such-flag"),
])
def test_evaluate_bad_arguments(run, capsys, args, says):
    assert main(["evaluate", str(run), *args]) == 2
    assert says in _one_line(capsys, "evaluate")


def test_usage_errors_are_one_line(capsys):
    assert main(["evaluate"]) == 2
    assert "required: run_dir" in _one_line(capsys, "evaluate")
    assert main(["plot"]) == 2
    assert "required: run_dirs" in _one_line(capsys, "plot")
    assert main(["plot", "somewhere", "--window"]) == 2  # --out has a default; --window takes a value
    assert "--window: expected one argument" in _one_line(capsys, "plot")


def test_non_finite_checkpoint_is_refused(run, capsys):
    path = list_checkpoints(run / "checkpoints")[-1][1]
    arrays = dict(np.load(path))
    name = next(k for k in arrays if "actor_params" in k and "kernel" in k)
    arrays[name] = np.full_like(arrays[name], np.nan)
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    assert main(["evaluate", str(run), "--json"]) == 1
    line = _one_line(capsys, "evaluate")
    assert str(path) in line and "non-finite values in actor_params" in line


def test_evaluate_json_is_strict(run, capsys):
    assert main(["evaluate", str(run), "--json", "--episodes", "2"]) == 0

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    result = json.loads(capsys.readouterr().out, parse_constant=refuse)
    assert len(result["returns"]) == 2


def test_directory_named_like_a_checkpoint(run, capsys):
    (run / "checkpoints" / "step-0000000300.npz").mkdir()
    before = _files(run)
    assert main(["train", "--resume", str(run), "--total-steps", "600", "--no-progress"]) == 2
    line = _one_line(capsys, "train")
    assert "step-0000000300.npz' is named like a checkpoint but is not a file" in line
    assert _files(run) == before


def test_finished_run_with_a_missing_output_resumes(run, capsys):
    """A 0-byte eval.json (an old, non-atomic writer) and no timing.json: not finished."""
    (run / "eval.json").write_bytes(b"")
    (run / "timing.json").unlink()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    capsys.readouterr()
    assert json.loads((run / "eval.json").read_text())["step"] == 400
    assert (run / "timing.json").exists()


@pytest.mark.parametrize("content, says", [
    ('{"step": 1}\n', "record 1 has no 'kind' field"),
    ('[1, 2]\n', "record 1 has no 'kind' field"),
    ('{"kind": "episode", "step": 5, "return": "abc"}\n', "record 1 (episode): field 'return' is 'abc', not a number"),
    ('{"kind": "eval", "step": 5, "mean_return": 1.0}\n', "field 'std_return' is None, not a number"),
    ("", "holds no episode or evaluation record; nothing to plot"),
    ('{"kind": "train", "step": 5}\n', "holds no episode or evaluation record"),
    ('{"kind": "epis', "line 1 is not valid JSON"),
])
def test_plot_of_bad_records(tmp_path, capsys, content, says):
    (tmp_path / "run").mkdir()
    metrics = tmp_path / "run" / "metrics.jsonl"
    metrics.write_text(content)
    assert main(["plot", str(tmp_path / "run"), "--out", str(tmp_path / "p.png")]) == 2
    line = _one_line(capsys, "plot")
    assert str(metrics) in line and says in line, line
    assert not (tmp_path / "p.png").exists()


def test_plot_into_an_existing_directory_reports_the_file(run, tmp_path, capsys):
    (tmp_path / "emptydir").mkdir()
    assert main(["plot", str(run), "--out", str(tmp_path / "emptydir")]) == 0
    out = capsys.readouterr().out.strip()
    assert out == f"wrote {tmp_path / 'emptydir.png'}"
    assert (tmp_path / "emptydir.png").stat().st_size > 1000
    assert not list((tmp_path / "emptydir").iterdir())


@pytest.mark.parametrize("field, value", [("per_alpha", "1e30"), ("per_alpha", "7"),
                                          ("per_eps", "1e-40")])
def test_priority_bounds(tmp_path, capsys, field, value):
    flag = "--" + field.replace("_", "-")
    assert main(["train", "--run-dir", str(tmp_path / "r"), "--buffer", "prioritized", flag, value]) == 2
    line = _one_line(capsys, "train")
    assert f"{field}=" in line and "allowed" in line
    assert not (tmp_path / "r").exists()


def test_plot_without_out_writes_beside_the_run(run, capsys):
    before = _files(run)
    assert main(["plot", str(run)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {run.parent / 'run.png'}"
    assert (run.parent / "run.png").stat().st_size > 1000
    assert _files(run) == before  # the run's own rewards.png untouched


def test_evaluate_run_is_the_library_call_behind_evaluate(run, capsys):
    from ddpg_jax.run_evaluation import evaluate_run

    before = _files(run)
    result = evaluate_run(run, episodes=2, eval_seed=7, progress=False)
    assert (result["env_id"], result["step"], result["episodes"], result["eval_seed"]) == ("Pendulum-v1", 400, 2, 7)
    assert result["checkpoint"].endswith("step-0000000400.npz") and len(result["returns"]) == 2
    assert main(["evaluate", str(run), "--json", "--episodes", "2", "--eval-seed", "7"]) == 0
    assert json.loads(capsys.readouterr().out) == result
    with pytest.raises(ValueError, match=r"episodes=0 is invalid"):
        evaluate_run(run, episodes=0)
    assert _files(run) == before


def test_actor_preact_penalty_is_a_checked_flag(tmp_path, capsys):
    """``--actor-preact-penalty``: a negative weight is one line naming the field, and
    nothing is written; a valid one reaches the config."""
    assert main(["train", "--run-dir", str(tmp_path / "r"), "--actor-preact-penalty", "-0.5"]) == 2
    line = _one_line(capsys, "train")
    assert "actor_preact_penalty=-0.5 is invalid; allowed: a number >= 0" in line
    assert not (tmp_path / "r").exists()
    assert main(["train", "--print-config", "--actor-preact-penalty", "0.01"]) == 0
    assert "actor_preact_penalty = 0.01\n" in capsys.readouterr().out
