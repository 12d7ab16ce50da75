"""Each script of examples/ runs on the public API, at tiny sizes."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
TINY = {
    "train_one.py": ["--total-steps", "200", "--hidden", "16", "--run-dir", "runs/one"],
    "many_seeds.py": ["--seeds", "8", "--total-steps", "200", "--hidden", "16", "--eval-episodes", "1",
                      "--out", "band.png"],
    "small_sweep.py": ["--total-steps", "100", "--hidden", "16", "--eval-episodes", "1", "--dir", "sweep"],
    "act_from_checkpoint.py": ["--train-steps", "200", "--episodes", "1"],
}


def test_every_example_is_tested():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(TINY)


def _run(name: str, cwd: Path) -> str:
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, str(EXAMPLES / name), *TINY[name]], cwd=cwd, env=env,
                         capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_train_one(tmp_path):
    assert "final evaluation -" in _run("train_one.py", tmp_path)
    assert (tmp_path / "runs" / "one" / "eval.json").exists()


@pytest.mark.slow
def test_many_seeds_plots_the_iqm_band_of_8_seeds(tmp_path):
    assert "over 8 seeds" in _run("many_seeds.py", tmp_path)
    assert (tmp_path / "band.png").stat().st_size > 0


@pytest.mark.slow
def test_small_sweep_runs_its_four_trials_and_reports(tmp_path):
    pytest.importorskip("optuna")
    out = _run("small_sweep.py", tmp_path)
    assert "4 trials complete" in out
    assert (tmp_path / "sweep" / "report" / "README.md").exists()


def test_act_from_checkpoint(tmp_path):
    assert _run("act_from_checkpoint.py", tmp_path).startswith("episode 0: return -")
