"""The one resume rule (``run.rule``), for every loop: ``total_steps``, ``checkpoint_every``
and ``keep_checkpoints`` may change on ``--resume``, nothing else; a run or batch that
stopped after its last checkpoint resumes to finish its outputs; a finished one is refused;
a run of a batch that diverges is marked and left out, while the others go on.

The on-device cases run the probe environment (``probe_env``), which compiles in seconds;
the host loop's failure after its last checkpoint is ``test_full_disk``'s.

Covers: ddpg_jax/run/__init__.py, ddpg_jax/run/files.py, ddpg_jax/run/health.py
Covers: ddpg_jax/run/payload.py
"""

from __future__ import annotations

import errno
import json

import pytest
from probe_env import CONFIG, ENV_ID

from ddpg_jax.checkpoint import list_checkpoints
from ddpg_jax.cli import main
from ddpg_jax.config import Config
from ddpg_jax.console import TrainingDiverged
from ddpg_jax.loop import train
from ddpg_jax.ondevice.batch import combinations
from ddpg_jax.ondevice.driver import resume_batch, train_runs
from ddpg_jax.run import RESUME_MUTABLE, with_changes
from ddpg_jax.runlog import read_metrics

SAME = ("metrics.jsonl", "episodes.csv", "eval.json")
FLAGS = ["--env-id", ENV_ID, "--hidden-sizes", "8", "--buffer-size", "200", "--batch-size", "8",
         "--learning-starts", "16", "--eval-every", "20", "--eval-episodes", "3",
         "--log-every", "10", "--no-progress"]


def _straight(root, config, seeds=(0, 1)):
    configs, names = combinations(config, list(seeds), {})
    return train_runs(configs, root, names, quiet=True)


def _assert_same(a, b, names=("seed0", "seed1")):
    for name in names:
        for f in SAME:
            assert (a / name / f).read_bytes() == (b / name / f).read_bytes(), (name, f)


def test_the_rule_names_the_field():
    config = Config()
    assert with_changes(config, {"total_steps": 5, "checkpoint_every": None}).total_steps == 5
    assert RESUME_MUTABLE == ("total_steps", "checkpoint_every", "keep_checkpoints")
    with pytest.raises(ValueError, match="batch_size=16 cannot change on --resume; allowed to "
                                         "change: total_steps, checkpoint_every, keep_checkpoints"):
        with_changes(config, {"batch_size": 16})


@pytest.mark.slow
def test_on_device_resume_changes_checkpoint_every_and_keep_checkpoints(tmp_path, capsys):
    root = tmp_path / "batch"
    assert main(["train", "--on-device", "--seeds", "0-1", "--run-dir", str(root),
                 "--total-steps", "40", "--checkpoint-every", "20", *FLAGS]) == 0
    assert main(["train", "--on-device", "--resume", str(root), "--total-steps", "60",
                 "--checkpoint-every", "30", "--keep-checkpoints", "1", "--no-progress"]) == 0
    capsys.readouterr()
    assert [s for s, _ in list_checkpoints(root / "seed1" / "checkpoints")] == [60]
    _straight(tmp_path / "straight", CONFIG)
    _assert_same(root, tmp_path / "straight")
    # Any other field is the run's own.
    with pytest.raises(ValueError, match="batch_size=16 cannot change on --resume"):
        resume_batch(root, 80, batch_size=16)
    assert main(["train", "--on-device", "--resume", str(root), "--total-steps", "80",
                 "--batch-size", "16"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("--batch-size cannot change; allowed with it: --total-steps, "
                              "--checkpoint-every, --keep-checkpoints") in err[0]


@pytest.mark.slow
def test_host_resume_changes_checkpoint_every_and_keep_checkpoints(tmp_path):
    config = Config(total_steps=200, hidden_sizes=(16,), buffer_size=400, batch_size=16,
                    learning_starts=32, eval_every=100, eval_episodes=1, log_every=50,
                    checkpoint_every=100)
    train(config, tmp_path / "run", quiet=True, progress=False)
    train(config.replace(total_steps=300, checkpoint_every=150, keep_checkpoints=1),
          tmp_path / "run", resume=True, quiet=True, progress=False)
    assert [s for s, _ in list_checkpoints(tmp_path / "run" / "checkpoints")] == [300]
    train(config.replace(total_steps=300), tmp_path / "straight", quiet=True, progress=False)
    for f in SAME:
        assert (tmp_path / "run" / f).read_bytes() == (tmp_path / "straight" / f).read_bytes(), f


@pytest.mark.slow
@pytest.mark.parametrize("eval_every", [20, 0], ids=["final-eval-on-grid", "final-eval-after-checkpoint"])
def test_a_batch_that_failed_after_its_last_checkpoint_resumes_to_finish(tmp_path, monkeypatch, eval_every):
    config = CONFIG.replace(eval_every=eval_every)
    _straight(tmp_path / "straight", config)
    root = tmp_path / "batch"

    def full_disk(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr("ddpg_jax.run.files.plot_runs", full_disk)
    with pytest.raises(OSError):
        _straight(root, config)
    assert (root / "seed0" / "eval.json").exists() and not (root / "seed1" / "eval.json").exists()
    monkeypatch.undo()
    configs, names = resume_batch(root)
    train_runs(configs, root, names, resume=True, quiet=True)
    _assert_same(root, tmp_path / "straight")
    for name in names:
        assert {"rewards.png", "timing.json"} <= {p.name for p in (root / name).iterdir()}
    with pytest.raises(ValueError, match="has finished its total_steps=60; allowed: --resume "
                                         "with a larger --total-steps"):
        train_runs(configs, root, names, resume=True, quiet=True)
    with pytest.raises(ValueError, match="total_steps=40 is invalid for --resume: the checkpoint .* "
                                         "is at step 60; allowed: total_steps >= 60"):
        configs, names = resume_batch(root, 40)
        train_runs(configs, root, names, resume=True, quiet=True)


@pytest.mark.slow
def test_a_diverging_run_is_marked_and_the_batch_goes_on(tmp_path, capsys):
    configs, names = combinations(CONFIG, [0], {"critic_lr": [1e-3, 1e30]})
    root = tmp_path / "batch"
    with pytest.raises(TrainingDiverged) as stopped:
        train_runs(configs, root, names, quiet=True)
    bad, good = root / names[1], root / names[0]
    marked = json.loads((bad / "diverged.json").read_text())
    message = str(stopped.value)
    assert message.startswith(f"run {names[1]}: step {marked['step']}: ") and marked["reason"] in message
    assert "the batch's other 1 runs trained to the end" in message
    kept = list_checkpoints(bad / "checkpoints")
    if kept:  # the last good checkpoint, named only where one was written
        assert marked["last_good_checkpoint"] == str(kept[-1][1]) and str(kept[-1][1]) in message
        assert kept[-1][0] < marked["found_at_step"]
    else:
        assert marked["last_good_checkpoint"] is None and "no checkpoint was written" in message
    assert not (bad / "eval.json").exists() and not (good / "diverged.json").exists()
    assert [r["step"] for r in read_metrics(good) if r["kind"] == "eval"] == [0, 20, 40, 60]
    assert json.loads((good / "eval.json").read_text())["step"] == 60
    # --resume leaves the marked run out: it does not diverge again.
    assert main(["train", "--on-device", "--resume", str(root), "--total-steps", "80",
                 "--no-progress"]) == 0
    assert f"leaving out the runs that diverged: {names[1]}" in capsys.readouterr().err
    assert json.loads((good / "eval.json").read_text())["step"] == 80
    assert (bad / "diverged.json").read_text() == json.dumps(marked, indent=2) + "\n"
