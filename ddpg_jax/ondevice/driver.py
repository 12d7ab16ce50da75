"""The host side of on-device runs: one compiled call per segment for all runs, a progress
bar, Ctrl-C at a segment boundary, run directories like the host loop's, and resume.

``train_runs(configs, root, names)`` trains the runs of one batch (``batch.check_batch``)
together and writes ``root/NAME/`` for each: ``config.json``, ``metrics.jsonl`` and
``episodes.csv`` (episode, train and eval records, as the host loop writes them; the
evaluations are the device's, on the same fixed starts), ``checkpoints/step-N.npz``
(loadable by ``resume.load_run``, so ``ddpg-jax evaluate`` runs them in Gymnasium),
``eval.json`` (the final policy evaluated in real Gymnasium on the host), ``rewards.png``
and ``timing.json``; and ``root/ondevice.json``, the batch's run names in order.

A checkpoint holds the run's ``TrainState``, next action and its observation as arrays
(the host loop's layout) and, in its JSON header, the rest of the carry (the pendulum's
state, the environment key, the episode's return so far) as exact values, so
``resume`` continues bit for bit.
"""

from __future__ import annotations

import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.atomic import write_atomic
from ddpg_jax.checkpoint import (
    CheckpointError,
    checkpoint_path,
    list_checkpoints,
    load_checkpoint,
    prune_checkpoints,
    read_header,
    remove_temporaries,
    save_checkpoint,
)
from ddpg_jax.config import Config
from ddpg_jax.console import Progress, StopSignals, TrainingDiverged, TrainingInterrupted
from ddpg_jax.envs import PendulumState
from ddpg_jax.evaluation import convergence_step, evaluate
from ddpg_jax.ondevice.batch import check_batch, check_memory, stacked_hyperparams
from ddpg_jax.ondevice.scan import Carry, make_runner, runs_sharding, seed_keys, segments
from ddpg_jax.plotting import plot_runs
from ddpg_jax.resources import available_memory
from ddpg_jax.run.payload import template
from ddpg_jax.run.rundir import CHECKPOINT_DIR, lock_run_dir, prepare_run_dir
from ddpg_jax.runlog import RunLog, read_metrics, rewind
from ddpg_jax.train_step import HEALTH_FIELDS, LOSS_FIELDS

MANIFEST = "ondevice.json"


def _eval_record(ev, i: int) -> dict[str, float]:
    """Run ``i``'s evaluation with ``evaluation.evaluate``'s fields (less ``returns``), as
    the host loop records them on Pendulum."""
    returns = np.asarray(ev.returns[i], np.float64)
    return {"mean_return": float(returns.mean()), "std_return": float(returns.std()),
            "mean_length": 200.0, "pendulum_upright_share": float(np.mean(ev.upright[i])),
            "pendulum_mean_abs_torque": float(np.mean(ev.abs_torque[i]))}


def _carry_extra(host: Carry, i: int) -> dict[str, Any]:
    """Run ``i``'s carry beyond the checkpoint's arrays, as exact JSON values."""
    return {"theta": float(host.env.theta[i]), "thetadot": float(host.env.thetadot[i]),
            "t": int(host.env.t[i]), "env_key": [int(x) for x in host.env_key[i]], "ep_return": float(host.ep_return[i])}


def _template(runner) -> dict[str, Any]:
    """The checkpointed pytree, the host loop's (``resume.template``): the state, the next
    action and the observation it is for."""
    env = runner.env
    return template(runner.ts, env.obs_dim, env.act_dim)


def resume_batch(root: str | Path, total_steps: int | None = None) -> tuple[list[Config], list[str]]:
    """The configs (from each run's newest checkpoint) and names of the batch in ``root``,
    with ``total_steps`` replaced where given."""
    root = Path(root)
    try:
        names = json.loads((root / MANIFEST).read_text())["runs"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"run_dir={str(root)!r} holds no readable {MANIFEST}; allowed: a "
                         "directory written by `ddpg-jax train --on-device`") from None
    configs = []
    for name in names:
        found = list_checkpoints(root / name / CHECKPOINT_DIR)
        if not found:
            raise ValueError(f"run_dir={str(root / name)!r} holds no checkpoint to resume from")
        config = Config.from_dict(read_header(found[-1][1])["config"], source=str(found[-1][1]))
        configs.append(config.replace(total_steps=total_steps) if total_steps else config)
    return configs, names


def _load(runner, run_dirs: list[Path], configs: list[Config]) -> tuple[Carry, int, list[dict]]:
    """The batch's carry from each run's newest checkpoint, its step, and each run's
    extra header; rewinds the metrics files once every checkpoint has been read."""
    trees, extras, steps = [], [], set()
    for run_dir, config in zip(run_dirs, configs, strict=True):
        step, path = list_checkpoints(run_dir / CHECKPOINT_DIR)[-1]
        tree, header = load_checkpoint(path, _template(runner))
        extra = header["extra"]
        if "ondevice" not in extra or not isinstance(extra.get("metrics"), dict):
            raise CheckpointError(f"checkpoint {str(path)!r} was not written by the on-device loop")
        saved = {k: v for k, v in header["config"].items() if k != "total_steps"}
        if saved != {k: v for k, v in config.to_dict().items() if k != "total_steps"}:
            raise CheckpointError(f"checkpoint {str(path)!r} was written with another config")
        trees.append(tree), extras.append(extra), steps.add(step)
    if len(steps) != 1:
        raise CheckpointError(f"the runs' newest checkpoints are at different steps {sorted(steps)}; "
                              "delete the newer ones to resume together")
    step = steps.pop()
    if configs[0].total_steps <= step:
        raise ValueError(f"total_steps={configs[0].total_steps} is invalid for --resume: the runs "
                         f"are at step {step}; allowed: --total-steps > {step}")
    for run_dir, extra in zip(run_dirs, extras, strict=True):
        rewind(run_dir, extra["metrics"], source=f"the checkpoint of {run_dir}")
        remove_temporaries(run_dir / CHECKPOINT_DIR)
    od = [e["ondevice"] for e in extras]

    def col(name, dtype):
        return jnp.asarray(np.asarray([o[name] for o in od], dtype))

    carry = Carry(
        train=jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *[t["state"] for t in trees]),
        action=jnp.asarray(np.stack([t["action"] for t in trees])),
        env=PendulumState(col("theta", np.float32), col("thetadot", np.float32), col("t", np.int32)),
        obs=jnp.asarray(np.stack([t["obs"] for t in trees])), env_key=col("env_key", np.uint32),
        ep_return=col("ep_return", np.float32))
    return carry, step, extras


def train_runs(configs: list[Config], root: str | Path, names: list[str], *, overwrite: bool = False,
               resume: bool = False, progress: bool | None = None, quiet: bool = False,
               on_segment=None, manifest: bool = True) -> list[dict[str, Any]]:
    """Trains ``configs`` as one batch on the device and writes ``root/NAME`` per run.

    Args:
      configs: the runs (``batch.combinations``); they differ only in seed and floats.
      root: the batch's directory.
      names: each run's directory name under ``root``.
      overwrite: replace earlier runs' files.
      resume: continue from the runs' newest checkpoints (``resume_batch``).
      progress: show a progress bar (default: when stderr is a terminal).
      quiet: print nothing.
      on_segment: called with the env step after each segment (tests use it).
      manifest: write ``root/ondevice.json`` (a sweep, whose batches share a root and are
        never resumed as batches, leaves it out).

    Returns:
      Per run: ``eval.json``'s contents plus ``run_dir``.

    Raises:
      ValueError: a bad config, batch, run directory or checkpoint.
      TrainingInterrupted: SIGINT/SIGTERM; checkpoints of the last segment were written.
      TrainingDiverged: a run's loss, Q or action became non-finite.
    """
    base = check_batch(configs)
    runner = make_runner(base)  # checks env_id
    check_memory(base, len(configs), runner.env.obs_dim, runner.env.act_dim, available_memory())
    root = Path(root)
    run_dirs = [root / name for name in names]
    with contextlib.ExitStack() as locks:  # each run directory's lock, held to the last file
        for run_dir in run_dirs:
            locks.enter_context(lock_run_dir(run_dir, create=not resume))
        return _train_locked(configs, base, runner, root, run_dirs, names, overwrite, resume,
                             progress, quiet, on_segment, manifest)


def _start(configs, runner, root, run_dirs, names, overwrite, resume, sharding, manifest):
    """The batch's first carry (new runs, or their newest checkpoints), its step and the
    episodes each run has finished; writes each ``config.json`` and the manifest."""
    if resume:
        carry, start, extras = _load(runner, run_dirs, configs)
        episodes = [e["episodes"] for e in extras]
    else:
        for run_dir in run_dirs:
            prepare_run_dir(run_dir, overwrite)
        hyperparams = stacked_hyperparams(configs)
        init = jax.vmap(runner.init, in_axes=(0, None if hyperparams is None else 0))
        carry = jax.jit(init)(seed_keys([c.seed for c in configs]), hyperparams)
        start, episodes = 0, [0] * len(configs)
    if sharding is not None:
        carry = jax.device_put(carry, sharding)
    for run_dir, config in zip(run_dirs, configs, strict=True):
        write_atomic(run_dir / "config.json", json.dumps(config.to_dict(), indent=2) + "\n")
    if manifest:
        write_atomic(root / MANIFEST, json.dumps({"runs": list(names)}, indent=2) + "\n")
    return carry, start, episodes


def _train_locked(configs, base, runner, root, run_dirs, names, overwrite, resume, progress,
                  quiet, on_segment, manifest) -> list[dict[str, Any]]:
    sharding = runs_sharding(len(configs))
    carry, start, episodes = _start(configs, runner, root, run_dirs, names, overwrite, resume,
                                    sharding, manifest)
    if progress is None:
        progress = sys.stderr.isatty() and not quiet
    bar = Progress(base.total_steps, progress, start)
    evaluate_all = jax.jit(jax.vmap(runner.evaluate))
    compiled: dict[tuple[int, bool], Any] = {}
    timing = {"compile_seconds": 0.0, "segment_seconds": 0.0, "steps": 0}

    def segment_fn(length: int, do_eval: bool):
        if (length, do_eval) not in compiled:
            def seg(c):
                c, out = runner.advance(c, length)
                return c, out, runner.evaluate(runner.ts.agent.policy_of(c.train.agent)) if do_eval else None
            t0 = time.perf_counter()
            compiled[length, do_eval] = jax.jit(jax.vmap(seg), donate_argnums=0,
                                                out_shardings=sharding).lower(carry).compile()
            timing["compile_seconds"] += time.perf_counter() - t0
        return compiled[length, do_eval]

    def write_eval(logs, step, ev):
        for i, log in enumerate(logs):
            log.write("eval", step=step, **_eval_record(ev, i))
        mean = float(np.mean(np.asarray(ev.returns)))
        bar.update(step, ev=mean)
        if not quiet:
            bar.log(f"step {step:>7d}  eval return, mean of {len(logs)} runs {mean:8.1f}")

    def save(logs, host, step):
        for i, (log, run_dir, config) in enumerate(zip(logs, run_dirs, configs, strict=True)):
            log.sync()
            tree = {"state": jax.tree.map(lambda x, i=i: x[i], host.train), "action": host.action[i],
                    "obs": host.obs[i]}
            extra = {"env_steps": step, "episodes": episodes[i], "ondevice": _carry_extra(host, i),
                     "metrics": log.position()}
            save_checkpoint(checkpoint_path(run_dir / CHECKPOINT_DIR, step), tree, config.to_dict(), extra)
            prune_checkpoints(run_dir / CHECKPOINT_DIR, config.keep_checkpoints)

    with contextlib.ExitStack() as stack:
        logs = [stack.enter_context(RunLog(d)) for d in run_dirs]
        signals = stack.enter_context(StopSignals())
        stack.callback(bar.stop)
        if resume and not quiet:
            bar.log(f"resuming {len(configs)} runs in {root} from step {start}")
        if not resume and base.eval_every:
            write_eval(logs, 0, evaluate_all(runner.ts.agent.policy_of(carry.train.agent)))
        saved_at = start
        for end, length, do_eval in segments(base, start):
            fn = segment_fn(length, do_eval)
            t0 = time.perf_counter()
            carry, out, ev = fn(carry)
            host = jax.tree.map(np.array, carry)  # a copy: the next call donates carry
            out = jax.tree.map(np.asarray, out)
            timing["segment_seconds"] += time.perf_counter() - t0
            timing["steps"] += length
            _check_health(host, names, end)
            _write_steps(logs, out, end - length, base.log_every, episodes)
            if on_segment is not None:
                on_segment(end)
            bar.update(end, rate=timing["steps"] * len(configs) / max(timing["segment_seconds"], 1e-9),
                       ret=float(np.mean(out.episode_return[out.done])) if out.done.any() else float("nan"))
            last = end == base.total_steps
            on_grid = bool(base.eval_every) and end % base.eval_every == 0
            if do_eval and on_grid:
                write_eval(logs, end, ev)
            due = base.checkpoint_every and end // base.checkpoint_every > saved_at // base.checkpoint_every
            if due or last or signals.signum:
                save(logs, host, end)
                saved_at = end
            if signals.signum and not last:
                raise TrainingInterrupted(signals.signum, end, checkpoint_path(
                    run_dirs[0] / CHECKPOINT_DIR, end), root)
            if last and not on_grid:  # after the checkpoint: a resume to more steps drops it
                write_eval(logs, end, ev)
    return _finish(runner, configs, run_dirs, host, timing)


def _check_health(host: Carry, names: list[str], step: int) -> None:
    health = np.asarray(host.train.health)
    bad = np.argwhere(health > 0)
    if bad.size:
        run, field = bad[0]
        raise TrainingDiverged(
            f"run {names[run]}: {HEALTH_FIELDS[field]} is non-finite at step {health[run, field]} "
            f"(found at step {step}); training stopped, the last good checkpoints are kept "
            "(a smaller actor_lr / critic_lr usually helps)")


def _write_steps(logs, out, begin: int, log_every: int, episodes: list[int]) -> None:
    """Episode and train records of one segment, in the host loop's order. Pendulum's
    episodes all last its 200-step time limit (it never terminates)."""
    length = out.done.shape[1]
    for i, log in enumerate(logs):
        for k in range(length):
            t = begin + k + 1
            if out.done[i, k]:
                episodes[i] += 1
                log.write("episode", episode=episodes[i], step=t,
                          **{"return": float(out.episode_return[i, k])}, length=200)
            if t % log_every == 0:
                log.write("train", step=t, updates=int(out.updates[i, k]),
                          **{f: float(getattr(out, f)[i, k]) for f in LOSS_FIELDS})


def _finish(runner, configs, run_dirs, host: Carry, timing) -> list[dict[str, Any]]:
    """Gymnasium evaluation of each final policy, eval.json, rewards.png, timing.json."""
    act = jax.jit(runner.ts.agent.act)
    results = []
    runs = len(configs)
    rate = timing["steps"] * runs / timing["segment_seconds"] if timing["segment_seconds"] else None
    for i, (config, run_dir) in enumerate(zip(configs, run_dirs, strict=True)):
        params = jax.tree.map(lambda x, i=i: x[i], runner.ts.agent.policy_of(host.train.agent))
        final = {"step": config.total_steps,
                 **evaluate(lambda o, p=params: act(p, o), config.env_id, config.eval_episodes,
                            config.eval_seed)}
        evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
        final["convergence_step"] = convergence_step([e["step"] for e in evals],
                                                     [e["mean_return"] for e in evals])
        final["best_mean_return"] = max(e["mean_return"] for e in evals)
        final["device_mean_return"] = evals[-1]["mean_return"]
        write_atomic(run_dir / "eval.json", json.dumps(final, indent=2, allow_nan=False) + "\n")
        plot_runs([run_dir], run_dir / "rewards.png")
        write_atomic(run_dir / "timing.json", json.dumps({
            "runs_in_call": runs, "compile_seconds": timing["compile_seconds"],
            "segment_seconds": timing["segment_seconds"], "aggregate_steps_per_second": rate,
            "steps_per_second": rate / runs if rate else None,
            "note": "on-device: all runs of the batch advance in one call per segment; "
                    "compile time apart; of the last part only when the runs were resumed",
        }, indent=2) + "\n")
        results.append({**final, "run_dir": str(run_dir),
                        "steps_per_second": rate / runs if rate else None})
    return results
