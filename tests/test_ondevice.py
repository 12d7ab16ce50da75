"""The on-device loop: vmap equals a loop, chunked equals one segment, resume is exact, run
directories evaluate in Gymnasium, both buffers and n-step run, the sharded runs axis, and
a short learning check (slow).

Numbers: on CPU, ``vmap(train)`` and separate ``train`` calls differ by an ulp where XLA
batches a matrix-vector product differently (the actor's forward pass, from the third env
step on); Adam then amplifies those ulps. In float32 the comparison is within 1e-6 over
the first updates and within 1e-3 (relative) over a whole short run (measured over the
300 steps below: 2e-7 in the losses and 3e-6 in the final parameters on an AMD EPYC).
In float64 the whole run, final parameters included, is within 1e-6 (measured: 2e-15 in
the losses, 8e-14 in the parameters): the gap is float32's rounding, not a difference of
semantics. Everything the host driver does (segments, interrupts, resume) is bitwise.

Covers: ddpg_jax/ondevice/batch.py, ddpg_jax/ondevice/driver.py, ddpg_jax/ondevice/scan.py
Covers: ddpg_jax/cli/values.py, ddpg_jax/seed_ranges.py, ddpg_jax/ondevice/batch_loop.py
"""

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.cli import main
from ddpg_jax.cli.values import parse_seeds, parse_values
from ddpg_jax.config import Config
from ddpg_jax.console import TrainingInterrupted
from ddpg_jax.hyperparams import check_same_structure, stack_hyperparams
from ddpg_jax.ondevice import make_runner, seed_keys, train, train_many
from ddpg_jax.ondevice.batch import check_memory, combinations
from ddpg_jax.ondevice.driver import resume_batch, train_runs
from ddpg_jax.run import load_run, write_batch
from ddpg_jax.runlog import read_metrics
from ddpg_jax.train_step import train_step_for

TINY = Config(total_steps=600, hidden_sizes=(32, 32), buffer_size=2000, batch_size=32,
              learning_starts=64, eval_every=0, eval_episodes=2, log_every=100,
              checkpoint_every=200)
SEEDS = [0, 1]


def _leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def _batch(config, root, **kw):
    configs, names = combinations(config, SEEDS, {})
    return train_runs(configs, root, names, quiet=True, **kw)


@pytest.mark.slow
def test_vmap_equals_a_loop_of_runs():
    cfg = TINY.replace(total_steps=300, log_every=1, checkpoint_every=0)
    many = train_many(cfg, seed_keys(SEEDS))
    swapped = train_many(cfg, seed_keys(SEEDS[::-1]))
    one = jax.jit(lambda k: train(cfg, k))
    for i, seed in enumerate(SEEDS):
        run = jax.tree.map(lambda x, i=i: x[i], many)
        # A run does not depend on the others in its batch, nor on its place: bitwise.
        assert _leaves_equal(run, jax.tree.map(lambda x, i=i: x[1 - i], swapped))
        alone = one(jax.random.PRNGKey(seed))
        assert int(run.state.env_steps) == 300
        # The first updates (learning starts at 64) agree within 1e-6 ...
        np.testing.assert_allclose(run.losses[:70], alone.losses[:70], rtol=1e-6, atol=1e-6)
        # ... and the whole run's curves within 1e-3 (Adam amplifies the ulps).
        np.testing.assert_allclose(run.episode_returns, alone.episode_returns, rtol=1e-3)
        np.testing.assert_allclose(run.eval.returns, alone.eval.returns, rtol=1e-3)


def _max_rel(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.slow
def test_vmap_equals_a_loop_in_float64_over_the_whole_run():
    """Without float32's rounding, the batched run and the lone runs are the same run
    throughout: every curve and every final parameter within 1e-6 relative (measured:
    under 1e-12). The float32 gaps above are rounding, not semantics."""
    cfg = TINY.replace(total_steps=300, log_every=1, checkpoint_every=0, eval_every=100)
    configs = [cfg.replace(actor_lr=lr, critic_lr=10 * lr) for lr in (1e-4, 3e-4)]
    with jax.enable_x64(True):
        keys = seed_keys(SEEDS)
        many = train_many(cfg, keys, dtype=jnp.float64)
        lrs = train_many(cfg, seed_keys([0, 0]), stack_hyperparams(configs, np.float64), dtype=jnp.float64)
        assert many.losses.dtype == jnp.float64 and many.state.agent.step.shape == (2,)
        for i, seed in enumerate(SEEDS):
            alone = jax.jit(lambda k: train(cfg, k, dtype=jnp.float64))(jax.random.PRNGKey(seed))
            lr_alone = jax.jit(lambda k, c=configs[i]: train(c, k, dtype=jnp.float64))(jax.random.PRNGKey(0))
            for batched, lone in ((jax.tree.map(lambda x, i=i: x[i], many), alone),
                                  (jax.tree.map(lambda x, i=i: x[i], lrs), lr_alone)):
                for got, want in ((batched.losses, lone.losses),
                                  (batched.episode_returns, lone.episode_returns),
                                  (batched.eval.returns, lone.eval.returns),
                                  *zip(jax.tree.leaves(batched.state.agent),
                                       jax.tree.leaves(lone.state.agent), strict=True)):
                    assert _max_rel(got, want) <= 1e-6
        assert not np.array_equal(lrs.losses[0], lrs.losses[1])


@pytest.mark.slow
def test_vmapped_learning_rates_equal_the_config_values():
    cfg = TINY.replace(total_steps=300, log_every=1, checkpoint_every=0)
    configs = [cfg.replace(actor_lr=lr, critic_lr=10 * lr) for lr in (1e-4, 3e-4)]
    keys = seed_keys([0, 0])
    many = train_many(cfg, keys, stack_hyperparams(configs))
    assert not np.array_equal(many.losses[0], many.losses[1])
    # The second value given as an array is the run with that value in its config (in a
    # batch, and alone), within the seeds' tolerances: with the value a compile-time
    # constant, XLA folds it into the arithmetic in another order.
    as_config = train_many(configs[1], keys)
    alone = jax.jit(lambda k: train(configs[1], k))(jax.random.PRNGKey(0))
    for run in (jax.tree.map(lambda x: x[1], as_config), alone):
        np.testing.assert_allclose(many.losses[1, :70], run.losses[:70], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(many.eval.returns[1], run.eval.returns, rtol=1e-3)
        np.testing.assert_allclose(many.episode_returns[1], run.episode_returns, rtol=1e-3)


@pytest.mark.slow
def test_network_init_is_the_host_loops():
    ts = train_step_for(TINY, 3, 1)
    carry = jax.jit(make_runner(TINY).init)(jax.random.PRNGKey(7))
    assert _leaves_equal(carry.train.agent, jax.jit(ts.init)(jax.random.PRNGKey(7)).agent)


@pytest.mark.slow
def test_chunked_equals_one_segment_and_resume_is_exact(tmp_path):
    # A background job (nohup, `cmd &` in a script) starts with SIGINT ignored, and
    # StopSignals leaves an ignored signal alone: give this process Python's default.
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _chunked_then_interrupted(tmp_path)
    finally:
        signal.signal(signal.SIGINT, previous)


def _chunked_then_interrupted(tmp_path):
    whole = _batch(TINY.replace(checkpoint_every=0), tmp_path / "one")
    chunked = _batch(TINY, tmp_path / "chunked")
    for a, b in zip(whole, chunked, strict=True):
        assert a["returns"] == b["returns"]
    for name in ("seed0", "seed1"):
        for f in ("metrics.jsonl", "episodes.csv", "eval.json"):
            assert (tmp_path / "one" / name / f).read_bytes() == (tmp_path / "chunked" / name / f).read_bytes()
        assert _leaves_equal(load_run(tmp_path / "one" / name)[2], load_run(tmp_path / "chunked" / name)[2])

    # Ctrl-C at the end of the first segment: checkpoints at step 200, then the resume
    # continues to the same files and state as the run that never stopped.
    def interrupt(step):
        if step == 200:
            os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(TrainingInterrupted) as stopped:
        _batch(TINY, tmp_path / "stopped", on_segment=interrupt)
    assert stopped.value.step == 200 and stopped.value.exit_code == 130
    configs, names = resume_batch(tmp_path / "stopped")
    train_runs(configs, tmp_path / "stopped", names, resume=True, quiet=True)
    for name in names:
        for f in ("metrics.jsonl", "episodes.csv", "eval.json"):
            assert (tmp_path / "stopped" / name / f).read_bytes() == (tmp_path / "chunked" / name / f).read_bytes()
        assert _leaves_equal(load_run(tmp_path / "stopped" / name)[2], load_run(tmp_path / "chunked" / name)[2])


def test_run_dirs_evaluate_in_gymnasium(tmp_path, capsys):
    root = tmp_path / "runs"
    args = ["train", "--on-device", "--seeds", "3-4", "--run-dir", str(root), "--no-progress",
            "--total-steps", "400", "--eval-every", "200", "--hidden-sizes", "32", "32",
            "--buffer-size", "2000", "--batch-size", "32", "--learning-starts", "64",
            "--eval-episodes", "2", "--log-every", "100", "--checkpoint-every", "200"]
    assert main(args) == 0
    assert "2 runs on the device" in capsys.readouterr().out
    assert json.loads((root / "ondevice.json").read_text())["runs"] == ["seed3", "seed4"]
    run = root / "seed4"
    assert {p.name for p in run.iterdir()} >= {"config.json", "metrics.jsonl", "episodes.csv",
                                              "eval.json", "checkpoints", "rewards.png", "timing.json"}
    assert json.loads((run / "config.json").read_text())["seed"] == 4
    records = read_metrics(run)
    kinds = [r["kind"] for r in records]
    assert kinds.count("episode") == 2 and kinds.count("train") == 4 and kinds.count("eval") == 3
    assert [r["step"] for r in records if r["kind"] == "eval"] == [0, 200, 400]
    assert (run / "episodes.csv").read_text().count("\n") == 3
    final = json.loads((run / "eval.json").read_text())
    # eval.json is Gymnasium's evaluation; the device's, on the same starts, agrees.
    assert final["mean_return"] == pytest.approx(final["device_mean_return"], rel=1e-3)
    assert main(["evaluate", str(run), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["returns"] == final["returns"]
    assert main(["plot", str(root / "seed3"), str(run), "--out", str(tmp_path / "p.png")]) == 0
    capsys.readouterr()
    # The host loop's --resume names the command that continues a batch.
    assert main(["train", "--resume", str(run), "--total-steps", "600"]) == 2
    assert "--on-device --resume" in capsys.readouterr().err


@pytest.mark.slow
def test_a_signal_in_the_last_segment_stops_before_the_outputs_and_resume_finishes(tmp_path):
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # as above
    try:
        whole = _batch(TINY, tmp_path / "whole")

        def interrupt(step):
            if step == TINY.total_steps:
                os.kill(os.getpid(), signal.SIGTERM)

        with pytest.raises(TrainingInterrupted) as stopped:
            _batch(TINY, tmp_path / "stopped", on_segment=interrupt)
    finally:
        signal.signal(signal.SIGINT, previous)
    assert stopped.value.step == TINY.total_steps and stopped.value.exit_code == 143
    assert not (tmp_path / "stopped" / "seed0" / "eval.json").exists()
    configs, names = resume_batch(tmp_path / "stopped")
    again = train_runs(configs, tmp_path / "stopped", names, resume=True, quiet=True)
    assert [r["returns"] for r in again] == [r["returns"] for r in whole]
    for name in names:
        for f in ("metrics.jsonl", "episodes.csv", "eval.json"):
            assert (tmp_path / "stopped" / name / f).read_bytes() == (tmp_path / "whole" / name / f).read_bytes()


def test_each_run_of_a_batch_records_its_batch_and_evaluate_and_resume_ignore_it(tmp_path, capsys):
    root = tmp_path / "runs"
    args = ["train", "--on-device", "--seeds", "0-1", "--actor-lr", "1e-4,3e-4", "--run-dir",
            str(root), "--no-progress", "--total-steps", "200", "--eval-every", "0",
            "--hidden-sizes", "32", "32", "--buffer-size", "2000", "--batch-size", "32",
            "--learning-starts", "64", "--eval-episodes", "1", "--checkpoint-every", "100"]
    assert main(args) == 0
    names = json.loads((root / "ondevice.json").read_text())["runs"]
    runs = [{"name": n, "seed": s, "actor_lr": lr} for lr in (1e-4, 3e-4) for n, s in
            ((f"seed{s}-actor_lr{lr!r}", s) for s in (0, 1))]
    assert [r["name"] for r in runs] == names
    for name in names:
        batch = json.loads((root / name / "batch.json").read_text())
        assert batch["run"] == name and batch["runs"] == runs and "resumed" not in batch
        assert "float32 rounding" in batch["note"] and "rerunning its chunk" in batch["note"]
    capsys.readouterr()
    assert main(["evaluate", str(root / names[1]), "--json"]) == 0
    assert main(["train", "--on-device", "--resume", str(root), "--total-steps", "300",
                 "--no-progress"]) == 0
    assert json.loads((root / names[0] / "batch.json").read_text())["runs"] == runs
    # A resume of fewer runs (the diverged ones left out) adds its membership.
    write_batch(tmp_path, "seed0", runs[:1], 300)
    write_batch(tmp_path, "seed0", runs[:1], 400)
    assert "resumed" not in json.loads((tmp_path / "batch.json").read_text())
    write_batch(tmp_path, "seed0", runs, 0)
    write_batch(tmp_path, "seed0", runs[:1], 300)
    write_batch(tmp_path, "seed0", runs[:1], 400)
    batch = json.loads((tmp_path / "batch.json").read_text())
    assert batch["runs"] == runs and batch["resumed"] == [{"from_step": 300, "runs": runs[:1]}]


@pytest.mark.parametrize("changes", [{"buffer": "prioritized"}, {"n_step": 3},
                                     {"twin_critics": True, "policy_delay": 2,
                                      "target_policy_noise": 0.2, "batch_norm": True}],
                         ids=["prioritized", "3-step", "td3"])
@pytest.mark.slow
def test_buffers_and_n_step(changes):
    cfg = TINY.replace(total_steps=300, checkpoint_every=0, **changes)
    out = train_many(cfg, seed_keys(SEEDS))
    assert np.all(np.isfinite(np.asarray(out.losses)))
    # Updates start once learning_starts items are ready (n-step items need n - 1 more steps).
    assert (np.asarray(out.state.agent.step) == 300 - 64 - (cfg.n_step - 1) + 1).all()
    assert (np.asarray(out.state.health) == 0).all()
    if cfg.buffer == "prioritized":  # priorities moved away from the initial maximum
        assert (np.asarray(out.state.buffer.max_priority) > 1).all()
    if cfg.twin_critics:  # vmapped over the runs like every other part of the state
        kernel = np.asarray(out.state.agent.critic_params["fc1"]["kernel"])
        assert kernel.shape[:2] == (len(SEEDS), 2)  # [runs, critics, fan_in, fan_out]


@pytest.mark.slow
def test_sharded_runs_axis_in_subprocess():
    code = (
        "import jax, numpy as np\n"
        "from ddpg_jax import compile_cache\n"
        "compile_cache.enable()  # the worker's cache, as the CLI uses it\n"
        "from ddpg_jax.config import Config\n"
        "from ddpg_jax.ondevice import train, train_many, seed_keys, runs_sharding\n"
        "cfg = Config(total_steps=200, hidden_sizes=(16, 16), buffer_size=500, batch_size=16,"
        " learning_starts=32, eval_every=100, eval_episodes=2, log_every=50)\n"
        "assert len(jax.devices()) == 2 and runs_sharding(4) is not None\n"
        "out = train_many(cfg, seed_keys([0, 1, 2, 3]))\n"
        "assert len(out.state.env_steps.sharding.device_set) == 2\n"
        "ref = jax.jit(jax.vmap(lambda k: train(cfg, k)))(seed_keys([0, 1, 2, 3]))\n"
        "same = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(out), jax.tree.leaves(ref)))\n"
        "np.testing.assert_allclose(out.eval.returns, ref.eval.returns, rtol=1e-3)\n"
        "print('bitwise' if same else 'close')\n"
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu", "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() in ("bitwise", "close")


def test_clear_errors(capsys):
    with pytest.raises(ValueError, match="no JAX environment.*allowed: 'Pendulum-v1'"):
        train(Config(env_id="BipedalWalker-v3"), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="buffer_size=100000 is invalid for 512 on-device runs"):
        check_memory(Config(hidden_sizes=(32, 32)), 512, 3, 1, available=2**30)
    check_memory(Config(), 8, 3, 1, available=2**34)
    with pytest.raises(ValueError, match="batch_size=64 differs from 128 across the runs"):
        check_same_structure([Config(), Config(batch_size=64)])
    assert parse_seeds("0-3,8") == [0, 1, 2, 3, 8]
    with pytest.raises(ValueError, match="seeds='3-1' is invalid"):
        parse_seeds("3-1")
    configs, names = combinations(Config(), [0, 1], {"actor_lr": [1e-4, 3e-4]})
    assert [c.actor_lr for c in configs] == [1e-4, 1e-4, 3e-4, 3e-4]
    assert names == ["seed0-actor_lr0.0001", "seed1-actor_lr0.0001",
                     "seed0-actor_lr0.0003", "seed1-actor_lr0.0003"]
    assert main(["train", "--on-device", "--env-id", "BipedalWalker-v3"]) == 2
    assert "allowed: 'Pendulum-v1'" in capsys.readouterr().err


@pytest.mark.slow
def test_two_seeds_learn_in_5000_steps():
    cfg = Config(total_steps=5000, eval_every=1000, eval_episodes=5)
    out = train_many(cfg, seed_keys(SEEDS))
    returns = np.asarray(out.eval.returns).mean(-1)  # [runs, evals]
    assert (returns[:, -1] > -400).all() and (returns[:, -1] - returns[:, 0] > 600).all(), returns


def test_a_batch_into_a_run_directory_another_process_writes_is_refused(tmp_path):
    """The on-device driver takes each run directory's lock, as train does."""
    from ddpg_jax.run.rundir import RunDirBusy, lock_run_dir

    config = Config(hidden_sizes=(8,), total_steps=50, eval_every=0, eval_episodes=1)
    with lock_run_dir(tmp_path / "seed1", create=True):
        with pytest.raises(RunDirBusy, match="seed1"):
            train_runs([config, config.replace(seed=1)], tmp_path, ["seed0", "seed1"], quiet=True)
    assert not (tmp_path / "seed0" / "metrics.jsonl").exists()


@pytest.mark.parametrize("text, says", [
    ("0-", "seeds='0-' has the open range '0-'"),
    ("", "seeds='' is empty"),
    ("0,0", "seeds='0,0' names seed 0 twice"),
    ("0-3,2", "names seed 2 twice"),
    ("3-1", "seeds='3-1' is invalid at '3-1'"),
    ("1,,2", "is invalid at ''"),
    ("0-99999", "names more than 10000 seeds"),
])
def test_seed_lists_that_name_no_clear_set_are_refused(text, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        parse_seeds(text)


def test_distinct_values_name_distinct_runs():
    configs, names = combinations(Config(), [0], {"actor_lr": [1e-4, 1.0000001e-4]})
    assert names == ["seed0-actor_lr0.0001", "seed0-actor_lr0.00010000001"]
    with pytest.raises(ValueError, match="gives a value twice"):
        combinations(Config(), [0], {"actor_lr": [1e-4, 0.0001]})
    with pytest.raises(ValueError, match="names a seed twice"):
        combinations(Config(), [1, 1], {})
    with pytest.raises(ValueError, match=re.escape("actor_lr='1e-4,0.0001' gives a value twice")):
        parse_values("actor_lr", "1e-4,0.0001")
    with pytest.raises(ValueError, match=re.escape("actor_lr='1e-4,' is invalid")):
        parse_values("actor_lr", "1e-4,")
