"""The command line, run as a user runs it: in a subprocess.

Covers: ddpg_jax/cli/__main__.py, ddpg_jax/cli/args.py, ddpg_jax/cli/runs.py
Covers: ddpg_jax/cli/train.py, ddpg_jax/info.py, ddpg_jax/lazy.py
"""

import json
import os
import re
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
    before = {p: p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file() and p.name != ".lock"}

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
    # Without --out: beside the run for one run, beside the runs for several; evaluate
    # and plot leave the run directory as it was.
    assert cli("plot", run).returncode == 0 and (run.parent / "run.png").stat().st_size > 10_000
    assert cli("plot", run, run).returncode == 0 and (run.parent / "plot.png").exists()
    assert {p: p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file() and p.name != ".lock"} == before
    plot_help = " ".join(cli("plot", "--help").stdout.split())
    assert "(default: 10)" in plot_help and "only reads the run directories" in plot_help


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
                 "host devices", "compile cache"):
        assert any(line.startswith(name + " ") for line in r.stdout.splitlines()), name
    # What the batched commands choose, and why (ddpg_jax.host_devices).
    assert re.search(r"^host devices +\d+ \(", r.stdout, re.M), r.stdout


def test_training_imports_neither_matplotlib_nor_torch_up_front():
    # matplotlib is imported when the figure is drawn, torch only by parity.
    code = ("import sys, ddpg_jax.cli, ddpg_jax.loop, ddpg_jax.evaluation; "
            "print([m for m in ('matplotlib', 'torch') if m in sys.modules])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_train_help_declares_every_option_with_its_default():
    from ddpg_jax.config import Config

    wide = dict(os.environ, COLUMNS="2000")  # help lines unwrapped
    r = subprocess.run([sys.executable, "-m", "ddpg_jax.cli", "train", "--help"], env=wide,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    text = " ".join(r.stdout.split())
    options = [line.split()[0].rstrip(",") for line in r.stdout.splitlines()
               if line.startswith("  --")]
    for name in Config.__dataclass_fields__:
        assert "--" + name.replace("_", "-") in options, name
    for option in ("--on-device", "--seeds", "--config", "--run-dir", "--resume", "--progress",
                   "--overwrite", "--track", "--print-config", "--compile-cache"):
        assert option in options, option
    assert text.count("(default: ") >= len(options) - 1  # -h, --help has none
    assert "(default: runs/ENV_ID-seedSEED; with --on-device, runs/ondevice-ENV_ID" in text
    # One declared command line: --on-device --help is the same help, its rules included.
    same = subprocess.run([sys.executable, "-m", "ddpg_jax.cli", "train", "--on-device", "--help"],
                          env=wide, capture_output=True, text=True, timeout=120)
    assert same.stdout == r.stdout
    assert "With --on-device: continue the batch in DIR; only --total-steps, --checkpoint-every, --keep-checkpoints, --no-progress" in text


def test_train_refuses_what_it_cannot_do_in_one_line(tmp_path, capsys):
    from ddpg_jax.cli import main

    cases = [
        (["--on-device", "--seeds", "0-"], "seeds='0-' has the open range '0-'"),
        (["--on-device", "--seeds", ""], "seeds='' is empty"),
        (["--on-device", "--seeds", "0,0"], "seeds='0,0' names seed 0 twice"),
        (["--on-device", "--actor-lr", "1e-4,1e-4"], "actor_lr='1e-4,1e-4' gives a value twice"),
        (["--on-device", "--actor-lr", "1e-4,0.0001"], "gives a value twice"),
        (["--seeds", "0,0"], "seeds='0,0' names seed 0 twice"),
        (["--seeds", "3-1"], "seeds='3-1' is invalid at '3-1'"),
        (["--seeds", " "], "seeds=' ' is empty"),
        (["--seeds", "0-9999"], "is invalid for 10000 runs in one process"),
        (["--seeds", "0-199", "--pixels"], "invalid for 200 runs in one process"),
        (["--vector", "async"], "vector='async' needs several runs; allowed: --vector with --seeds"),
        (["--on-device", "--seeds", "0-1", "--vector", "sync"], "vector='sync' is the host vector loop's"),
        (["--seeds", "0-1", "--print-config"], "--print-config shows one run's config"),
        (["--seeds", "0-1", "--randomize", "mass=0.8:1.2"], "randomize='mass=0.8:1.2' needs the on-device loop"),
        (["--seeds", "0-1", "--demos", str(tmp_path / "demos.npz")], "is the single host loop's"),
        (["--on-device", "--pixels", "--randomize", "mass=0.8:1.2"], "randomize='mass=0.8:1.2' is invalid"),
        (["--resume", str(tmp_path / "runs"), "--vector", "sync"], "vector='sync' needs several runs"),
        (["--on-device", "--resume", str(tmp_path / "runs"), "--tau", "0.1"],
         "--tau cannot change; allowed with it: --total-steps, --checkpoint-every, --keep-checkpoints, --no-progress, --compile-cache"),
        (["--on-device", "--track", "tensorboard"], "--track is the host loop's"),
        (["--total", "5"], "unrecognized arguments: --total 5"),
    ]
    for argv, says in cases:
        rc = main(["train", "--run-dir", str(tmp_path / "runs"), *argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and says in err[0], (argv, err)
        assert not (tmp_path / "runs").exists()


def test_on_device_resume_takes_the_options_its_message_allows(tmp_path, capsys):
    """Each option the refusal names as allowed gets past the check (to the missing
    manifest of this empty directory)."""
    from ddpg_jax.cli import main

    for extra in (["--no-progress"], ["--total-steps", "600"], ["--compile-cache", "off"],
                  ["--no-progress", "--total-steps", "600", "--run-dir", str(tmp_path)]):
        assert main(["train", "--on-device", "--resume", str(tmp_path), *extra]) == 2
        err = capsys.readouterr().err
        assert "holds no readable ondevice.json" in err and "cannot change" not in err, (extra, err)
