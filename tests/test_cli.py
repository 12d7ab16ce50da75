"""The command line, run as a user runs it: in a subprocess."""

import json
import subprocess
import sys

import pytest

SMALL = ["--hidden-sizes", "32", "32", "--buffer-size", "2000", "--batch-size", "32",
         "--learning-starts", "32", "--eval-episodes", "2"]


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ddpg_jax.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def test_train_evaluate_plot_smoke(tmp_path):
    run = tmp_path / "run"
    toml = tmp_path / "c.toml"
    toml.write_text('total_steps = 400\neval_every = 200\nseed = 5\nnoise = "gaussian"\n')
    r = cli("train", "--config", toml, "--run-dir", run, *SMALL, "--seed", "6")
    assert r.returncode == 0, r.stderr
    config = json.loads((run / "config.json").read_text())
    assert config["total_steps"] == 400 and config["noise"] == "gaussian"  # from the file
    assert config["seed"] == 6  # the flag overrides the file
    final = json.loads((run / "eval.json").read_text())
    assert {"mean_return", "std_return"} <= set(final)
    assert "final eval" in r.stdout

    r = cli("evaluate", run, "--json")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    assert result["mean_return"] == pytest.approx(final["mean_return"])  # same fixed starts

    r = cli("evaluate", run, "--episodes", "1", "--eval-seed", "3", "--video", tmp_path / "v.gif")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "v.gif").stat().st_size > 0 and "mean_return" in r.stdout

    r = cli("plot", run, run, "--out", tmp_path / "curves.png")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "curves.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, field",
    [
        (["--actor-lr", "-1"], "actor_lr"),
        (["--tau", "1.5"], "tau"),
        (["--tau", "0"], "tau"),
        (["--batch-size", "5000", "--buffer-size", "1000"], "batch_size"),
        (["--env-id", "NoSuchEnv-v0"], "env_id"),
        (["--env-id", "CartPole-v1"], "env_id"),
        (["--gamma", "nan"], "gamma"),
        (["--total-steps", "0"], "total_steps"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path, args, field):
    r = cli("train", "--run-dir", tmp_path / "run", *args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "allowed" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "run" / "metrics.jsonl").exists()


def test_bad_config_file_and_run_dir(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text("no_such_field = 3\n")
    r = cli("train", "--config", toml)
    assert r.returncode == 2 and "no_such_field" in r.stderr and "Traceback" not in r.stderr
    r = cli("evaluate", tmp_path)
    assert r.returncode == 2 and "config.json" in r.stderr and "Traceback" not in r.stderr
    r = cli("frobnicate")
    assert r.returncode == 2 and "unknown command" in r.stderr
