"""The command line, run as a user runs it: in a subprocess.

Covers: ddpg_jax/cli/__main__.py, ddpg_jax/cli/args.py, ddpg_jax/cli/runs.py
Covers: ddpg_jax/cli/train.py, ddpg_jax/info.py, ddpg_jax/lazy.py
"""

import json
import subprocess
import sys

import pytest

SMALL = ["--hidden-sizes", "32", "32", "--buffer-size", "2000", "--batch-size", "32",
         "--learning-starts", "32", "--eval-episodes", "2"]


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ddpg_jax.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 400-step run from a TOML file and flags: (run directory, the train call's result)."""
    tmp = tmp_path_factory.mktemp("trained")
    toml = tmp / "c.toml"
    toml.write_text('total_steps = 400\neval_every = 200\nseed = 5\nnoise = "gaussian"\n')
    r = cli("train", "--config", toml, "--run-dir", tmp / "run", *SMALL, "--seed", "6")
    return tmp / "run", r


@pytest.mark.slow
def test_train_evaluate_plot_smoke(trained, tmp_path):
    run, r = trained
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
    assert result["step"] == 400 and result["checkpoint"].endswith("step-0000000400.npz")

    r = cli("evaluate", run, "--episodes", "1", "--eval-seed", "3", "--video", tmp_path / "v.gif")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "v.gif").stat().st_size > 0 and "mean_return" in r.stdout
    assert "step-0000000400.npz (step 400)" in r.stdout  # says what it evaluated
    assert "XDG_RUNTIME_DIR" not in r.stderr  # SDL runs without a display driver

    r = cli("plot", run, run, "--out", tmp_path / "curves.png")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "curves.png").stat().st_size > 10_000
    # Without --out: next to the run for one run, beside the runs for several.
    (run / "rewards.png").unlink()
    assert cli("plot", run).returncode == 0 and (run / "rewards.png").stat().st_size > 10_000
    assert cli("plot", run, run).returncode == 0 and (run.parent / "plot.png").exists()
    assert "(default: 10)" in " ".join(cli("plot", "--help").stdout.split())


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


@pytest.mark.slow
def test_rerun_from_a_runs_config_json_is_bitwise_identical(trained, tmp_path):
    run, r = trained
    assert r.returncode == 0, r.stderr
    again = tmp_path / "again"
    r = cli("train", "--config", run / "config.json", "--run-dir", again)
    assert r.returncode == 0, r.stderr
    for name in ("config.json", "metrics.jsonl", "episodes.csv", "eval.json"):
        assert (again / name).read_bytes() == (run / name).read_bytes(), name


def test_print_config_output_is_a_config_file(tmp_path, capsys):
    from ddpg_jax.cli import main
    from ddpg_jax.config import Config

    toml = tmp_path / "c.toml"
    toml.write_text('seed = 3\nnoise = "gaussian"\nper_eps = 1e-7\n')
    assert main(["train", "--config", str(toml), "--hidden-sizes", "64", "64", "--tau", "0.01",
                 "--print-config"]) == 0
    printed = capsys.readouterr().out
    expected = Config(seed=3, noise="gaussian", per_eps=1e-7, hidden_sizes=(64, 64), tau=0.01)
    dumped = tmp_path / "dumped.toml"
    dumped.write_text(printed)
    assert Config.from_toml(dumped) == expected
    assert main(["train", "--config", str(dumped), "--print-config"]) == 0
    assert capsys.readouterr().out == printed
    assert not (tmp_path / "runs").exists()


def test_version_and_info():
    r = cli("--version")
    assert r.returncode == 0 and r.stdout.startswith("ddpg-jax 0.")
    r = cli("info")
    assert r.returncode == 0, r.stderr
    for name in ("jax", "jaxlib", "ml_dtypes", "flax", "optax", "gymnasium", "torch", "devices",
                 "compile cache"):
        assert any(line.startswith(name + " ") for line in r.stdout.splitlines()), name


def test_training_imports_neither_matplotlib_nor_torch_up_front():
    # matplotlib is imported when the figure is drawn, torch only by parity.
    code = ("import sys, ddpg_jax.cli, ddpg_jax.loop, ddpg_jax.evaluation; "
            "print([m for m in ('matplotlib', 'torch') if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr
