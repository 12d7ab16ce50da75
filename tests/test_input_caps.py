"""Config and sweep files are capped in what they may hold (file size, nesting, string and
list lengths, layers and widths, trials and seeds): past a cap, one short line at once,
never a traceback, a minutes-long enqueue or compile, or a line as long as the value."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from ddpg_jax.config import MAX_FILE_BYTES, MAX_LAYERS, MAX_STRING, MAX_WIDTH, Config


def _one_short_line(text: str, *needles: str) -> None:
    assert "\n" not in text and len(text) < 1000, text[:1200]  # the allowed fields take ~680
    for needle in needles:
        assert needle in text, text


@pytest.mark.parametrize("depth", [5_000, 100_000])
@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_a_deeply_nested_config_file_is_one_line(tmp_path, depth, suffix):
    path = tmp_path / f"deep{suffix}"
    inner = "[" * depth + "]" * depth
    path.write_text(f"hidden_sizes = {inner}\n" if suffix == ".toml" else f'{{"hidden_sizes": {inner}}}')
    with pytest.raises(ValueError) as e:
        Config.from_file(path)
    _one_short_line(str(e.value), str(path), "too deeply")


def test_a_config_file_over_the_size_cap_is_refused_before_it_is_parsed(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(f'env_id = "{"x" * (2 * MAX_FILE_BYTES)}"\n')
    with pytest.raises(ValueError) as e:
        Config.from_toml(path)
    _one_short_line(str(e.value), str(path), f"at most {MAX_FILE_BYTES} bytes")


@pytest.mark.parametrize(("values", "needle"), [
    ({"env_id": "x" * 100_000}, f"env_id=<a string of 100000 characters> is invalid; allowed: at most {MAX_STRING}"),
    ({"noise": "o" * 10_000}, "noise=<a string of 10000 characters>"),
    ({"hidden_sizes": [8] * 100_000}, f"hidden_sizes=<a list of 100000 layers> is invalid; allowed: at most {MAX_LAYERS} layers"),
    ({"hidden_sizes": [8, MAX_WIDTH + 1]}, f"of at most {MAX_WIDTH} units"),
])
def test_config_values_over_their_caps_are_one_short_line(values, needle):
    with pytest.raises(ValueError) as e:
        Config.from_dict(values)
    _one_short_line(str(e.value), needle)


def test_caps_leave_the_largest_allowed_values_alone():
    config = Config.from_dict({"env_id": "Pendulum-v1", "hidden_sizes": [MAX_WIDTH] + [8] * (MAX_LAYERS - 1)})
    assert len(config.hidden_sizes) == MAX_LAYERS
    with pytest.raises(ValueError, match="env_id"):  # long, but a string the checks go on to judge
        Config.from_dict({"env_id": "a:" + "b" * (MAX_STRING - 2)})


def test_a_deeply_nested_value_given_directly_is_one_line():
    deep: list = [8]
    for _ in range(100_000):
        deep = [deep]
    with pytest.raises(ValueError) as e:
        Config.from_dict({"hidden_sizes": deep})
    _one_short_line(str(e.value), "hidden_sizes")


def test_the_cli_refuses_a_config_with_a_huge_env_id_in_one_short_line(tmp_path, capsys):
    from ddpg_jax.cli import main

    path = tmp_path / "c.toml"
    path.write_text(f'env_id = "{"Pendulum" * 50_000}"\n')
    assert main(["train", "--config", str(path), "--run-dir", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    _one_short_line(err, "env_id=<a string of 400000 characters>")
    assert not (tmp_path / "run").exists()


# -- sweep files -----------------------------------------------------------------------------

pytest.importorskip("optuna")

from ddpg_jax.sweep.spec import MAX_SEEDS, MAX_TRIALS, MAX_VALUES, SweepFileError, load_spec  # noqa: E402


def _sweep(path: Path, sweep: str = "total_steps = 100\n", space: str = "actor_lr = [1e-4]\n", base: str = "") -> Path:
    path.write_text(f"[sweep]\n{sweep}\n[base]\n{base}\n[space]\n{space}")
    return path


SEVEN_BY_TEN = "".join(f"{name} = [{', '.join(str(v) for v in range(1, 11))}]\n"
                       for name in ("batch_size", "learning_starts", "eval_every", "log_every",
                                    "checkpoint_every", "keep_checkpoints", "warmup_steps"))


def test_a_grid_of_ten_million_points_is_refused_at_once_with_its_count(tmp_path, capsys):
    from ddpg_jax.cli import main

    path = _sweep(tmp_path / "g.toml", space=SEVEN_BY_TEN)
    t0 = time.monotonic()
    with pytest.raises(SweepFileError) as e:
        load_spec(path)
    _one_short_line(str(e.value), "[space]", "10000000 points", f"at most {MAX_TRIALS}")
    assert main(["sweep", str(path), "--dir", str(tmp_path / "out")]) == 2
    assert time.monotonic() - t0 < 30 and not (tmp_path / "out").exists()
    _one_short_line(capsys.readouterr().err.strip(), "10000000 points")


@pytest.mark.parametrize(("sweep", "space", "needle"), [
    ('total_steps = 100\nsampler = "random"\ntrials = 1000000000\n', "actor_lr = [1e-4]\n",
     f"[sweep].trials: 1000000000 is too large; allowed: at most {MAX_TRIALS}"),
    ('total_steps = 100\nseeds = "0-5000"\n', "actor_lr = [1e-4]\n",
     f"[sweep].seeds: '0-5000' names 5001 seeds; allowed: at most {MAX_SEEDS}"),
    (f"total_steps = 100\nseeds = [{', '.join(map(str, range(2000)))}]\n", "actor_lr = [1e-4]\n",
     "names 2000 seeds"),
    ('total_steps = 100\nseeds = "0-99999999999999999999999"\n', "actor_lr = [1e-4]\n", "[sweep].seeds"),
    ("total_steps = 100\n", f"actor_lr = [{', '.join(['1e-4'] * 5000)}]\n",
     f"[space].actor_lr: is a list of 5000 values; allowed: at most {MAX_VALUES}"),
    ('total_steps = 100\nsampler = "random"\ntrials = 2\n',
     f"batch_size = {{ choice = [{', '.join(['64'] * 5000)}] }}\n", "choice is a list of 5000 values"),
    (f'total_steps = 100\nsampler = "{"r" * 100_000}"\n', "actor_lr = [1e-4]\n", "[sweep].sampler: 'rrr"),
    (f'total_steps = 100\nname = "{"n" * 1000}"\n', "actor_lr = [1e-4]\n", "at most 128 characters"),
    ("total_steps = 100\n", f"{'k' * 100_000} = [1]\n", "[space].kkk"),
    ("total_steps = 100\nhost_baseline_runs = 1000000\n", "actor_lr = [1e-4]\n", "at most 1000"),
    ("total_steps = 100\nsampler_seed = 99999999999999999999\n", "actor_lr = [1e-4]\n", "[sweep].sampler_seed"),
    ("total_steps = 100\n", "actor_lr = [1e-4]\n", None),  # the base below
])
def test_sweep_values_over_their_caps_are_one_short_line(tmp_path, sweep, space, needle):
    base = "" if needle else f'env_id = "{"E" * 200_000}"\n'
    path = _sweep(tmp_path / "s.toml", sweep, space, base)
    t0 = time.monotonic()
    with pytest.raises(SweepFileError) as e:
        load_spec(path)
    _one_short_line(str(e.value), str(path), needle or "env_id=<a string of 200000 characters>")
    assert time.monotonic() - t0 < 10


@pytest.mark.parametrize("depth", [5_000, 100_000])
def test_a_deeply_nested_sweep_file_is_one_line(tmp_path, depth):
    path = _sweep(tmp_path / "d.toml", space=f"actor_lr = {'[' * depth}{']' * depth}\n")
    with pytest.raises(SweepFileError) as e:
        load_spec(path)
    _one_short_line(str(e.value), str(path), "too deeply")


def test_a_sweep_file_over_the_size_cap_and_a_huge_integer_are_one_line(tmp_path):
    path = _sweep(tmp_path / "big.toml", space=f"actor_lr = [{', '.join(['1e-4'] * 300_000)}]\n")
    with pytest.raises(SweepFileError) as e:
        load_spec(path)
    _one_short_line(str(e.value), str(path), f"at most {MAX_FILE_BYTES} bytes")
    path = _sweep(tmp_path / "int.toml", sweep=f"total_steps = {'9' * 5000}\n")
    with pytest.raises(SweepFileError) as e:
        load_spec(path)
    _one_short_line(str(e.value), str(path), "not valid TOML")


def test_json_nesting_within_python_limits_still_reads(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"hidden_sizes": [16, 16]}))
    assert Config.from_file(path).hidden_sizes == (16, 16)
