"""A full disk at each write point of a run's end (and at one checkpoint mid-run): the
last good checkpoint stays whole, the CLI prints one line, and once space returns
``--resume`` finishes the run with the files of a run that never failed, byte for byte.

The disk fills (``ENOSPC``) when the temporary of one output is synced, as a real full
disk fails a write or its ``fsync``; every other file is written as usual.
"""

import errno
import os
from pathlib import Path

import numpy as np
import pytest

from ddpg_jax.checkpoint import list_checkpoints, read_header
from ddpg_jax.cli import main
from ddpg_jax.config import Config
from ddpg_jax.loop import train

# 1 000 steps, checkpoints every 300: the end writes step-0000001000.npz (not on the
# schedule), then evaluates and writes eval.json, rewards.png and timing.json.
CONFIG = Config(total_steps=1000, hidden_sizes=(16, 16), buffer_size=1000, batch_size=16,
                learning_starts=32, eval_every=300, eval_episodes=1, log_every=100,
                checkpoint_every=300)
FLAGS = ["--total-steps", "1000", "--hidden-sizes", "16", "16", "--buffer-size", "1000",
         "--batch-size", "16", "--learning-starts", "32", "--eval-every", "300",
         "--eval-episodes", "1", "--log-every", "100", "--checkpoint-every", "300",
         "--no-progress"]
SAME = ("config.json", "metrics.jsonl", "episodes.csv", "eval.json", "rewards.png")


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("straight") / "run"
    train(CONFIG, run_dir, quiet=True, progress=False)
    return run_dir


def _fill_disk_at(monkeypatch, target: str) -> None:
    """``os.fsync`` of a temporary of ``target`` fails with ENOSPC."""
    real = os.fsync

    def fsync(fd):
        name = os.path.basename(os.readlink(f"/proc/self/fd/{fd}"))
        if name.startswith(os.path.basename(target) + ".") and ".tmp" in name:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def _arrays(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files if k != "__header__"}


@pytest.mark.slow
@pytest.mark.parametrize("target, newest", [
    ("checkpoints/step-0000000600.npz", 300),  # mid-run, for comparison
    ("checkpoints/step-0000001000.npz", 900),
    ("eval.json", 1000),
    ("rewards.png", 1000),
    ("timing.json", 1000),
])
def test_full_disk_at_the_end_then_resume(straight, tmp_path, monkeypatch, capsys, target, newest):
    run_dir = tmp_path / "run"
    _fill_disk_at(monkeypatch, target)
    assert main(["train", "--run-dir", str(run_dir), *FLAGS]) == 1
    err = capsys.readouterr().err
    errors = [line for line in err.splitlines() if "error" in line]
    assert errors == [f"ddpg-jax train: error: cannot write {str(run_dir / target)!r}: "
                      "No space left on device"], err
    assert "Traceback" not in err
    # The last good checkpoint is whole, and no temporary is left.
    step, path = list_checkpoints(run_dir / "checkpoints")[-1]
    assert step == newest
    read_header(path)
    _arrays(path)
    assert not list(run_dir.rglob("*.tmp*"))
    assert not (run_dir / target).exists()

    monkeypatch.undo()  # space returns
    assert main(["train", "--resume", str(run_dir), "--no-progress"]) == 0
    capsys.readouterr()
    for name in SAME:
        assert (run_dir / name).read_bytes() == (straight / name).read_bytes(), name
    assert (run_dir / "timing.json").exists()
    ours, theirs = list_checkpoints(run_dir / "checkpoints"), list_checkpoints(straight / "checkpoints")
    assert [s for s, _ in ours] == [s for s, _ in theirs]
    a, b = _arrays(ours[-1][1]), _arrays(theirs[-1][1])
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    # Finished now: a second resume is refused.
    assert main(["train", "--resume", str(run_dir), "--no-progress"]) == 2
    assert "has finished its total_steps=1000" in capsys.readouterr().err
