"""Fuzzed ``evaluate`` and ``plot``: random argument values over damaged run directories
(files missing, truncated, garbled, or of the wrong kind), the way the config fuzz test
drives ``train``. Every case exits 0, or non-zero with exactly one line on stderr; none
raises (a traceback), and none changes an input file.
"""

import hashlib
import shutil
from pathlib import Path

import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st

from ddpg_jax.cli import main
from ddpg_jax.config import Config
from ddpg_jax.loop import train

CONFIG = Config(total_steps=300, hidden_sizes=(8,), buffer_size=500, batch_size=8,
                learning_starts=16, eval_every=100, eval_episodes=1, log_every=50,
                checkpoint_every=100, keep_checkpoints=2)
TARGETS = ("config.json", "metrics.jsonl", "checkpoints/step-0000000300.npz",
           "checkpoints/step-0000000200.npz", "checkpoints", "eval.json")


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("finished") / "run"
    train(CONFIG, run_dir, quiet=True, progress=False)
    return run_dir


def _damage(run_dir: Path, target: str, how: str, where: float, data: bytes) -> None:
    p = run_dir / target
    if not p.exists():  # removed by an earlier damage
        return
    if how == "missing":
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    elif how == "wrong kind":  # a directory for a file, a file for a directory
        if p.is_dir():
            shutil.rmtree(p)
            p.write_bytes(data)
        else:
            p.unlink()
            p.mkdir()
    elif p.is_file():
        raw = bytearray(p.read_bytes())
        cut = int(where * len(raw))
        if how == "truncated":
            p.write_bytes(bytes(raw[:cut]))
        else:  # garbled: overwrite bytes at a random place
            raw[cut: cut + len(data)] = data
            p.write_bytes(bytes(raw))


damages = st.lists(
    st.tuples(st.sampled_from(TARGETS), st.sampled_from(["missing", "wrong kind", "truncated", "garbled"]),
              st.floats(0, 1), st.binary(min_size=1, max_size=64)),
    max_size=2,
)
# Half of them valid, so that cases run to the end too.
numbers = st.one_of(st.integers(1, 3), st.integers(0, 3), st.integers(-3, 3),
                    st.sampled_from([2**31, 10**9, 2**32, 2**40, "x", "1.5", "", "nan", "-0"]))
out_names = st.sampled_from(["p.png", "p.pdf", "p", "p.xyz", "file/p.png", "d/e/p.svg", "v.gif",
                             "v.mp4", "v.txt", "file/v.gif"])


def _hashes(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _check(argv: list[str], command: str, inputs: Path, capsys) -> None:
    before = _hashes(inputs)
    code = main(argv)  # a traceback would be an exception here
    err = capsys.readouterr().err
    event(f"exit {code}")  # --hypothesis-show-statistics: how many cases ran to the end
    if code != 0:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"ddpg-jax {command}: error: "), (argv, err)
        assert len(lines[0]) < 600
    assert _hashes(inputs) == before, argv


def _setup(finished, tmp_path_factory, damage):
    root = tmp_path_factory.mktemp("case")
    run_dir = root / "in" / "run"
    shutil.copytree(finished, run_dir)
    for target, how, where, data in damage:
        _damage(run_dir, target, how, where, data)
    out = root / "out"
    out.mkdir()
    (out / "file").write_text("a file, not a directory")
    return root / "in", run_dir, out


def _flag(name: str, value) -> list[str]:
    return [] if value is None else [name, str(value)]


@pytest.mark.slow
@settings(max_examples=25, deadline=None)
@given(damage=damages, episodes=st.one_of(st.none(), numbers), seed=st.one_of(st.none(), st.none(), numbers),
       checkpoint=st.sampled_from([None, "checkpoints/step-0000000200.npz", "metrics.jsonl",
                                   "checkpoints", "nope.npz"]),
       video=st.one_of(st.none(), out_names), as_json=st.booleans())
def test_evaluate_fuzz(finished, tmp_path_factory, capsys, damage, episodes, seed, checkpoint,
                       video, as_json):
    inputs, run_dir, out = _setup(finished, tmp_path_factory, damage)
    if video in ("v.gif", "v.mp4"):
        episodes = 1 if episodes is None else episodes  # keep valid cases short
    argv = ["evaluate", str(run_dir), *_flag("--episodes", episodes), *_flag("--eval-seed", seed),
            *_flag("--checkpoint", checkpoint and run_dir / checkpoint),
            *_flag("--video", video and out / video), *(["--json"] if as_json else [])]
    _check(argv, "evaluate", inputs, capsys)


@settings(max_examples=40, deadline=None)
@given(damage=damages, window=st.one_of(st.none(), numbers), out_name=out_names,
       runs=st.lists(st.sampled_from(["run", "run/metrics.jsonl", "missing", "run/config.json"]),
                     min_size=1, max_size=2))
def test_plot_fuzz(finished, tmp_path_factory, capsys, damage, window, out_name, runs):
    inputs, _, out = _setup(finished, tmp_path_factory, damage)
    argv = ["plot", *(str(inputs / r) for r in runs), "--out", str(out / out_name),
            *_flag("--window", window)]
    _check(argv, "plot", inputs, capsys)
