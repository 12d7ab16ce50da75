"""Fuzzed configs: values and types of every kind (NaN, inf, negative, zero, huge, wrong
types, unknown keys), from a dict, a TOML file and the command line. Every case either
trains or ends with one line naming the field; none ends in a traceback from inside JAX
or Gymnasium.

Covers: ddpg_jax/config.py, ddpg_jax/config_checks.py, ddpg_jax/config_text.py
"""

import dataclasses
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import ddpg_jax
from ddpg_jax.cli import main
from ddpg_jax.config import INT32_MAX, SEED_FIELDS, UINT32_MAX, Config
from ddpg_jax.envs import make_env
from ddpg_jax.loop import TrainingDiverged, train
from ddpg_jax.resources import check_resources

ROOT = Path(ddpg_jax.__file__).resolve().parents[1]
NAMES = [f.name for f in dataclasses.fields(Config)]
# A small base so that valid cases are cheap; the fuzzed fields override it.
TINY = dict(total_steps=50, hidden_sizes=[8], buffer_size=64, batch_size=8,
            learning_starts=16, eval_every=0, eval_episodes=1, checkpoint_every=0)
_, PENDULUM = make_env("Pendulum-v1")

ascii_text = st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=12)
scalars = st.one_of(
    st.integers(-3, 3),
    st.integers(),
    st.sampled_from([2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**63, 10**40, -(10**40), 10**400]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0, 1e-300, 1e300, 3.5e38, 0.5, 2.5]),
    st.booleans(),
    ascii_text,
    st.sampled_from(["ou", "gaussian", "Pendulum-v1", "CartPole-v1", "os:system", "", "nan"]),
)
values = st.one_of(
    scalars,
    st.lists(st.one_of(st.integers(-2, 40), st.sampled_from([0, 10**12, True, 1.5, "8"])), max_size=4),
    st.dictionaries(ascii_text, st.integers(), max_size=2),
)
keys = st.one_of(st.sampled_from(NAMES), st.sampled_from(["unknown", "Gamma", "total-steps", "ddpg"]))
overrides = st.dictionaries(keys, values, min_size=1, max_size=3)


def _classify(values: dict) -> Config | str:
    """The config, or the error line."""
    try:
        return Config.from_dict(values, source="fuzz")
    except ValueError as e:
        return str(e)


def _names_a_field(msg: str, changed) -> bool:
    return any(str(k) in msg for k in changed)


def _check_error(msg: str, changed) -> None:
    # One line; an unknown field's message lists the allowed fields (44 names, ~620 chars).
    assert "\n" not in msg and len(msg) < 800, msg
    assert _names_a_field(msg, changed), (msg, changed)


def _check_parsed(config: Config) -> None:
    """What holds of every config that parses: each field has its default's type and is in
    range, and the config survives to_dict/from_dict, JSON and TOML unchanged."""
    for f in dataclasses.fields(Config):
        value, default = getattr(config, f.name), f.default
        if f.name == "hidden_sizes":
            assert type(value) is tuple and value and all(type(h) is int and 1 <= h <= INT32_MAX
                                                          for h in value), value
        elif isinstance(default, float):
            assert type(value) is float and math.isfinite(value), (f.name, value)
        elif type(default) is int:
            assert type(value) is int and 0 <= value <= (
                UINT32_MAX if f.name in SEED_FIELDS else INT32_MAX), (f.name, value)
        else:
            assert type(value) is type(default), (f.name, value)
    assert 0.0 <= config.gamma <= 1.0 and 0.0 < config.tau <= 1.0
    assert config.batch_size <= config.buffer_size and 1 <= config.learning_starts <= config.buffer_size
    assert config.total_steps >= 1 and 1 <= config.n_step <= config.buffer_size
    assert Config.from_dict(config.to_dict()) == config
    assert Config.from_dict(json.loads(json.dumps(config.to_dict(), allow_nan=False))) == config
    assert Config.from_dict(tomllib.loads(config.to_toml())) == config


def _check_valid(config: Config) -> None:
    """What train() checks before it builds anything: the environment and the sizes."""
    try:
        _, spec = make_env(config.env_id)
    except ValueError as e:
        _check_error(str(e), ["env_id"])
        return
    try:
        check_resources(config, spec)
    except ValueError as e:
        _check_error(str(e), ["buffer_size", "hidden_sizes", "batch_size"])


@settings(max_examples=400, suppress_health_check=list(HealthCheck))
@given(overrides)
def test_from_dict_either_validates_or_names_the_field(changes):
    result = _classify({**TINY, **changes})
    if isinstance(result, str):
        _check_error(result, changes)
    else:
        _check_parsed(result)
        _check_valid(result)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def _toml(values: dict) -> str:
    return "".join(f"{json.dumps(k)} = {_toml_value(v)}\n" for k, v in values.items())


@settings(max_examples=150, suppress_health_check=list(HealthCheck))
@given(overrides)
def test_toml_either_validates_or_names_the_field(tmp_path_factory, changes):
    assume(all(abs(v) < 10**300 for v in changes.values() if isinstance(v, int)))  # TOML: 64-bit
    values = {**TINY, **changes}
    path = tmp_path_factory.mktemp("toml") / "c.toml"
    path.write_text(_toml(values))
    try:
        config = Config.from_toml(path)
    except ValueError as e:
        msg = str(e)
        assert "\n" not in msg and str(path) in msg, msg
        assert _names_a_field(msg, changes) or "not valid TOML" in msg, msg
        if "not valid TOML" not in msg:
            assert isinstance(_classify(values), str)  # the same verdict as from a dict
        return
    assert config == _classify(values)
    _check_parsed(config)
    _check_valid(config)


@settings(max_examples=60)
@given(st.binary(max_size=200))
def test_garbage_toml_names_the_file(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("toml") / "c.toml"
    path.write_bytes(data)
    try:
        config = Config.from_toml(path)
    except ValueError as e:
        assert "\n" not in str(e) and str(path) in str(e)
    else:  # e.g. an empty or comment-only file: the defaults
        _check_parsed(config)


def test_unreadable_config_files(tmp_path):
    for path, reason in ((tmp_path / "missing.toml", "does not exist"), (tmp_path, "cannot be read")):
        with pytest.raises(ValueError, match=reason):
            Config.from_toml(path)
    (tmp_path / "big.toml").write_text("total_steps = " + "9" * 5000 + "\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        Config.from_toml(tmp_path / "big.toml")
    (tmp_path / "list.toml").write_text("ddpg = [1, 2]\n")
    with pytest.raises(ValueError, match="unknown field 'ddpg'"):
        Config.from_toml(tmp_path / "list.toml")


@pytest.mark.parametrize("changes, field", [
    ({"gamma": math.nan}, "gamma"),
    ({"critic_lr": math.inf}, "critic_lr"),
    ({"actor_lr": 10**400}, "actor_lr"),
    ({"noise_scale": 1e39}, "noise_scale"),
    ({"tau": 0.0}, "tau"),
    ({"batch_size": 0}, "batch_size"),
    ({"total_steps": -5}, "total_steps"),
    ({"total_steps": 2**31}, "total_steps"),
    ({"seed": 2**32}, "seed"),
    ({"seed": 1.0}, "seed"),
    ({"learning_starts": 10**40}, "learning_starts"),
    ({"hidden_sizes": []}, "hidden_sizes"),
    ({"hidden_sizes": [8, True]}, "hidden_sizes"),
    ({"hidden_sizes": "8"}, "hidden_sizes"),
    ({"hidden_sizes": [2**31 - 1]}, "hidden_sizes"),
    ({"hidden_sizes": [8] * 1000}, "hidden_sizes"),
    ({"noise": "pink"}, "noise"),
    ({"env_id": "os:system"}, "env_id"),
    ({"eval_episodes": 10**6}, "eval_episodes"),
    ({"checkpoint_every": -1}, "checkpoint_every"),
    ({"keep_checkpoints": 0}, "keep_checkpoints"),
    ({"bootstrap_on_truncation": "yes"}, "bootstrap_on_truncation"),
    ({"gammma": 0.9}, "gammma"),
])
def test_known_bad_values(changes, field):
    msg = _classify({**TINY, **changes})
    assert isinstance(msg, str), msg
    if field == "gammma":  # a misspelt field gets the nearest name
        assert "(did you mean 'gamma'?)" in msg, msg
    assert msg.startswith(f"fuzz: {field}=") or f"unknown field '{field}'" in msg, msg
    _check_error(msg, [field])


@pytest.mark.parametrize("changes, field", [
    ({"buffer_size": 2**31 - 1, "batch_size": 8}, "buffer_size"),
    ({"hidden_sizes": [2**16, 2**16]}, "hidden_sizes"),  # at the width cap, too large for memory
    ({"env_id": "CartPole-v1"}, "env_id"),
    ({"env_id": "NoSuchEnv-v0"}, "env_id"),
    ({"env_id": "Pendulum-v1 "}, "env_id"),
])
def test_valid_config_that_cannot_run_names_the_field(changes, field):
    config = Config.from_dict({**TINY, **changes})
    with pytest.raises(ValueError, match=field) as e:
        train(config, "/nonexistent/never-written", quiet=True)
    assert "\n" not in str(e.value)


# Valid values at the edges of their ranges: these must train (or stop on a non-finite
# value with its one line), never crash.
edge = st.fixed_dictionaries({
    "total_steps": st.sampled_from([1, 40]),
    "seed": st.sampled_from([0, 2**32 - 1]),
    "eval_seed": st.sampled_from([0, 2**32 - 1]),
    "gamma": st.sampled_from([0.0, 1.0]),
    "tau": st.sampled_from([1e-30, 1.0]),
    "actor_lr": st.sampled_from([1e-30, 10.0]),
    "critic_lr": st.sampled_from([1e-30, 10.0]),
    "noise": st.sampled_from(["ou", "gaussian"]),
    "noise_scale": st.sampled_from([1e-30, 1e6]),
    "ou_theta": st.sampled_from([0.0, 2.0]),
    "ou_mu": st.sampled_from([-1e30, 0.0]),
    "warmup_steps": st.sampled_from([0, 2**31 - 1]),
    "buffer_size": st.sampled_from([1, 16]),
    "batch_size": st.sampled_from([1, 16]),
    "learning_starts": st.sampled_from([1, 16]),
    "hidden_sizes": st.sampled_from([[1], [3, 1]]),
    "eval_every": st.sampled_from([0, 20]),
    "log_every": st.sampled_from([1, 2**31 - 1]),
    "checkpoint_every": st.sampled_from([0, 1, 7]),
    "keep_checkpoints": st.sampled_from([1, 5]),
    "bootstrap_on_truncation": st.booleans(),
    "buffer": st.sampled_from(["uniform", "prioritized"]),
    "n_step": st.sampled_from([1, 16]),
    "per_alpha": st.sampled_from([0.0, 10.0]),
    "per_beta0": st.sampled_from([0.0, 1.0]),
    "per_beta_steps": st.sampled_from([1, 2**31 - 1]),
    "per_eps": st.sampled_from([1e-30, 1e6]),
})


@pytest.mark.filterwarnings("ignore:No artists with labels")  # a plot of zero episodes
@settings(max_examples=2, suppress_health_check=list(HealthCheck))
@given(edge)
@pytest.mark.slow
def test_valid_edge_configs_train(tmp_path_factory, values):
    config = _classify({**values, "eval_episodes": 1})
    assume(isinstance(config, Config))
    run_dir = tmp_path_factory.mktemp("edge")
    try:
        result = train(config, run_dir / "run", quiet=True, progress=False)
    except TrainingDiverged as e:
        assert "\n" not in str(e) and str(e).startswith("step ")
        return
    assert result["mean_length"] == 200


def test_cli_flags_fail_with_one_line(capsys, tmp_path):
    cases = [
        (["--gamma", "nan"], "gamma"),
        (["--hidden-sizes", "0"], "hidden_sizes"),
        (["--hidden-sizes", "a", "b"], "--hidden-sizes"),
        (["--seed", "-1"], "seed"),
        (["--noise", "pink"], "--noise"),
        (["--env-id", "CartPole-v1"], "env_id"),
        (["--frobnicate", "3"], "--frobnicate"),
        (["--config", str(tmp_path / "nope.toml")], "nope.toml"),
    ]
    for argv, field in cases:
        capsys.readouterr()
        rc = main(["train", "--run-dir", str(tmp_path / "run"), *argv])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1 and field in err[0], (argv, rc, err)
        assert not (tmp_path / "run").exists()


def _subprocess(*argv: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "ddpg_jax.cli", *argv], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=180)


def test_cli_subprocess_cases(tmp_path):
    """Through a real process: exit status 2 and one line on stderr."""
    bad = tmp_path / "bad.toml"
    bad.write_text('gamma = 0.9\nlearning_rate = 1e-3\n')
    nan = tmp_path / "nan.toml"
    nan.write_text("tau = nan\n")
    for argv, field in (
        (["train", "--config", str(bad)], "unknown field 'learning_rate'"),
        (["train", "--config", str(nan)], "tau=nan"),
        (["train", "--total-steps", "abc"], "--total-steps"),
    ):
        proc = _subprocess(*argv, "--run-dir", str(tmp_path / "run"))
        err = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(err) == 1 and field in err[0], (argv, proc.stderr)
