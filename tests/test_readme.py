"""The README's "From Python" example runs as written.

Covers: ddpg_jax/__init__.py
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _from_python_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## From Python\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1, "the From Python section holds one python block"
    return blocks[0]


@pytest.mark.slow
def test_from_python_example_runs(tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run([sys.executable, "-c", _from_python_example()], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=600, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("final evaluation: -") and lines[1].startswith("5 episodes from seed 123: -")
    assert (tmp_path / "runs" / "from-python" / "eval.json").exists()


def test_the_sweeps_example_is_the_shipped_grid_2x2_sweep_file(tmp_path):
    pytest.importorskip("optuna")
    from ddpg_jax.sweep.spec import load_spec

    section = (ROOT / "README.md").read_text().split("## Sweeps\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```toml\n(.*?)```", section, re.S)
    assert blocks, "the Sweeps section shows a sweep file"
    (tmp_path / "grid_2x2.toml").write_text(blocks[0])
    shown = load_spec(tmp_path / "grid_2x2.toml")
    shipped = load_spec(ROOT / "experiments" / "sweeps" / "grid_2x2.toml")
    assert {**vars(shown), "path": None} == {**vars(shipped), "path": None}
    for path in sorted((ROOT / "experiments" / "sweeps").glob("*.toml")):
        load_spec(path)  # every shipped sweep file passes its checks


def test_the_shipped_presets_load_and_the_tuned_one_changes_what_the_readme_says():
    from ddpg_jax.config import Config

    folder = ROOT / "experiments" / "final_return"
    assert Config.from_toml(folder / "tutorial_defaults.toml") == Config()
    tuned = Config.from_toml(folder / "pendulum_tuned.toml")
    changed = {k: v for k, v in vars(tuned).items() if v != getattr(Config(), k)}
    # lr_final_fraction = 0.1 is written out in the file, and is also the default.
    assert changed == {"critic_lr": 3e-4, "n_step": 3, "warmup_steps": 1000,
                       "noise_decay_steps": 10_000, "noise_final_fraction": 0.3,
                       "lr_decay_steps": 20_000}
    assert tuned.lr_final_fraction == 0.1
    section = (ROOT / "README.md").read_text().split("### A tuned preset", 1)[1].split("\n## ", 1)[0]
    assert "--config experiments/final_return/pendulum_tuned.toml" in section
    for path in sorted(folder.glob("*.toml")):
        Config.from_toml(path)  # every shipped config file is a valid config


def test_the_environment_configs_load_and_name_their_environments():
    from ddpg_jax.config import Config

    configs = {p.stem: Config.from_toml(p) for p in sorted((ROOT / "experiments" / "envs").glob("*.toml"))}
    assert configs["mountaincar"].env_id == "MountainCarContinuous-v0"
    bipedal = configs["bipedal_td3"]
    assert bipedal.env_id == "BipedalWalker-v3" and bipedal.twin_critics and bipedal.policy_delay == 2
    assert bipedal.target_policy_noise == 0.2
    assert configs["pendulum_pixels"].pixels
