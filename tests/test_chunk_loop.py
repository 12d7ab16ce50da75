"""A batch trained in chunks: each chunk's runs are the runs of that chunk trained alone,
bit for bit, with their own ``batch.json`` naming the chunk; ``ondevice.json`` records the
chunks, and a resume continues every chunk bit for bit; chunks that carry different
values of a float hyperparameter each train with their own.

Covers: ddpg_jax/ondevice/chunk_loop.py
"""

import json
import os
import signal

import jax
import pytest

from ddpg_jax.config import Config
from ddpg_jax.console import TrainingInterrupted
from ddpg_jax.ondevice.batch import combinations
from ddpg_jax.ondevice.driver import resume_batch, train_runs
from ddpg_jax.run import load_run

TINY = Config(total_steps=300, hidden_sizes=(16, 16), buffer_size=1000, batch_size=16,
              learning_starts=32, eval_every=100, eval_episodes=1, log_every=50,
              checkpoint_every=100)
FILES = ("metrics.jsonl", "episodes.csv", "eval.json")


def _same_runs(a, b, names):
    for name in names:
        for f in FILES:
            assert (a / name / f).read_bytes() == (b / name / f).read_bytes(), (name, f)
        assert all((x == y).all() for x, y in zip(jax.tree.leaves(load_run(a / name)[2]),
                                                  jax.tree.leaves(load_run(b / name)[2]), strict=True))


@pytest.mark.slow
def test_chunks_are_their_own_runs_and_resume_bitwise(tmp_path):
    configs, names = combinations(TINY, [0, 1, 2], {})
    results = train_runs(configs, tmp_path / "chunked", names, quiet=True, max_runs=2)
    assert [r["run_dir"] for r in results] == [str(tmp_path / "chunked" / n) for n in names]
    manifest = json.loads((tmp_path / "chunked" / "ondevice.json").read_text())
    assert manifest == {"runs": names, "chunks": [["seed0", "seed1"], ["seed2"]]}
    for name, mates in (("seed0", ["seed0", "seed1"]), ("seed2", ["seed2"])):
        batch = json.loads((tmp_path / "chunked" / name / "batch.json").read_text())
        assert [r["name"] for r in batch["runs"]] == mates and batch["devices"] == 1
    timing = json.loads((tmp_path / "chunked" / "seed2" / "timing.json").read_text())
    assert timing["runs_in_call"] == 1 and timing["runs_in_batch"] == 3
    # The first chunk is the batch of its two runs alone.
    train_runs(configs[:2], tmp_path / "alone", names[:2], quiet=True)
    _same_runs(tmp_path / "chunked", tmp_path / "alone", names[:2])

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as test_ondevice
    try:
        with pytest.raises(TrainingInterrupted) as stopped:
            train_runs(configs, tmp_path / "stopped", names, quiet=True, max_runs=2,
                       on_segment=lambda step: step == 100 and os.kill(os.getpid(), signal.SIGINT))
    finally:
        signal.signal(signal.SIGINT, previous)
    assert stopped.value.step == 100
    assert not (tmp_path / "stopped" / "seed2" / "eval.json").exists()
    again, again_names = resume_batch(tmp_path / "stopped")
    train_runs(again, tmp_path / "stopped", again_names, resume=True, quiet=True)  # chunks from the manifest
    _same_runs(tmp_path / "chunked", tmp_path / "stopped", names)


@pytest.mark.slow
def test_each_chunk_trains_with_its_own_values(tmp_path):
    configs, names = combinations(TINY.replace(total_steps=100, checkpoint_every=0), [0],
                                  {"actor_lr": [1e-4, 1e-2]})
    train_runs(configs, tmp_path, names, quiet=True, max_runs=1)  # one chunk per value
    low, high = ((tmp_path / n / "metrics.jsonl").read_text() for n in names)
    assert low != high
