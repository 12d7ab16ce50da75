"""The host side of on-device runs: one compiled call per segment for all runs, a progress
bar, Ctrl-C at a segment boundary, and each run's lifecycle through the ``run`` package.

``train_runs(configs, root, names)`` trains the runs of one batch (``batch.check_batch``)
together and writes ``root/NAME/`` for each, as the host loop writes a run directory:
``config.json``, ``metrics.jsonl`` and ``episodes.csv`` (episode, train and eval records;
the evaluations are the device's, on the same fixed starts), ``checkpoints/step-N.npz``
(``run.payload``'s one format, with the environment's state as arrays; ``run.load_run``
reads them, so ``ddpg-jax evaluate`` runs them in Gymnasium), ``eval.json`` (the final
policy evaluated in real Gymnasium on the host), ``rewards.png`` and ``timing.json``;
and ``root/ondevice.json``, the batch's run names in order.

``resume=True`` continues every run from its newest checkpoint under the one resume rule
(``run.rule``), bit for bit; a batch that stopped after its last checkpoint, in its final
evaluation or outputs, resumes to finish them.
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
from ddpg_jax.checkpoint import CheckpointError
from ddpg_jax.config import Config
from ddpg_jax.console import Progress, StopSignals, TrainingInterrupted
from ddpg_jax.envs import JaxEnv, jax_env_template
from ddpg_jax.evaluation import evaluate
from ddpg_jax.ondevice.batch import check_batch, check_memory, stacked_hyperparams
from ddpg_jax.ondevice.scan import Carry, make_runner, runs_sharding, seed_keys, segments
from ddpg_jax.resources import available_memory
from ddpg_jax.run.files import write_config, write_outputs
from ddpg_jax.run.health import check_health
from ddpg_jax.run.payload import JAX, Counters, save_payload, template
from ddpg_jax.run.resume import ResumePoint, commit_point, read_point
from ddpg_jax.run.rule import check_not_finished, resume_config
from ddpg_jax.run.rundir import CHECKPOINT_DIR, lock_run_dir, prepare_run_dir
from ddpg_jax.runlog import RunLog
from ddpg_jax.train_step import LOSS_FIELDS

MANIFEST = "ondevice.json"


def resume_batch(root: str | Path, total_steps: int | None = None,
                 **changes: Any) -> tuple[list[Config], list[str]]:
    """The configs (from each run's newest checkpoint) and names of the batch in ``root``,
    with ``total_steps`` and any other field the resume rule lets change
    (``run.RESUME_MUTABLE``: ``checkpoint_every``, ``keep_checkpoints``) replaced where
    given (not None)."""
    root = Path(root)
    try:
        names = json.loads((root / MANIFEST).read_text())["runs"]
    except (OSError, ValueError, KeyError, TypeError):
        raise ValueError(f"run_dir={str(root)!r} holds no readable {MANIFEST}; allowed: a "
                         "directory written by `ddpg-jax train --on-device`") from None
    changes = {"total_steps": total_steps, **changes}
    return [resume_config(root / name, changes) for name in names], names


def _stack(*xs) -> jax.Array:
    return jnp.asarray(np.stack(xs))


def _row(tree: Any, i: int) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


def train_runs(configs: list[Config], root: str | Path, names: list[str], *, overwrite: bool = False,
               resume: bool = False, progress: bool | None = None, quiet: bool = False,
               on_segment=None, manifest: bool = True, env: JaxEnv | None = None) -> list[dict[str, Any]]:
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
      env: the JAX environment (default: ``env_id``'s, ``envs.make_jax_env``).

    Returns:
      Per run: ``eval.json``'s contents plus ``run_dir``.

    Raises:
      ValueError: a bad config, batch, run directory or checkpoint.
      TrainingInterrupted: SIGINT/SIGTERM; checkpoints of the last segment were written.
      TrainingDiverged: a run's loss, Q, action or parameters became non-finite.
    """
    base = check_batch(configs)
    runner = make_runner(base, env)  # checks env_id
    spec = runner.env.spec
    check_memory(base, len(configs), spec.obs_dim, spec.act_dim, available_memory())
    root = Path(root)
    batch = _Batch(configs, runner, root, list(names), quiet)
    with contextlib.ExitStack() as locks:  # each run directory's lock, held to the last file
        for run_dir in batch.run_dirs:
            locks.enter_context(lock_run_dir(run_dir, create=not resume))
        batch.start(resume, overwrite, manifest)
        if progress is None:
            progress = sys.stderr.isatty() and not quiet
        return batch.train(Progress(base.total_steps, progress, batch.step), resume, on_segment)


class _Batch:
    """The runs of one batch: the device carry, each run's counters and files."""

    def __init__(self, configs: list[Config], runner, root: Path, names: list[str], quiet: bool):
        self.configs, self.base, self.runner, self.root, self.names = configs, configs[0], runner, root, names
        self.run_dirs = [root / name for name in names]
        self.quiet = quiet
        self.sharding = runs_sharding(len(configs))
        self.evaluate_all = jax.jit(jax.vmap(runner.evaluate))
        self.compiled: dict[tuple[int, bool], Any] = {}
        self.timing = {"compile_seconds": 0.0, "segment_seconds": 0.0, "steps": 0}
        self.tmpl = template(runner.ts, runner.env.spec.obs_dim, runner.env.spec.act_dim,
                             jax_env_template(runner.env))
        self.last_saved: list[Path | None] = [None] * len(configs)

    def start(self, resume: bool, overwrite: bool, manifest: bool) -> None:
        """The batch's first carry (new runs, or their newest checkpoints), its step and
        each run's counters; writes each ``config.json`` and the manifest."""
        if resume:
            self.carry, self.step, self.counters = self.load()
        else:
            for run_dir in self.run_dirs:
                prepare_run_dir(run_dir, overwrite)
            hyperparams = stacked_hyperparams(self.configs)
            init = jax.vmap(self.runner.init, in_axes=(0, None if hyperparams is None else 0))
            self.carry = jax.jit(init)(seed_keys([c.seed for c in self.configs]), hyperparams)
            self.step, self.counters = 0, [Counters() for _ in self.configs]
        if self.sharding is not None:
            self.carry = jax.device_put(self.carry, self.sharding)
        for run_dir, config in zip(self.run_dirs, self.configs, strict=True):
            write_config(run_dir, config)
        if manifest:
            write_atomic(self.root / MANIFEST, json.dumps({"runs": list(self.names)}, indent=2) + "\n")

    def load(self) -> tuple[Carry, int, list[Counters]]:
        """Reads and checks every run's newest checkpoint, then cuts each run's metrics
        files back to it: the carry, the step, the counters."""
        points: list[ResumePoint] = [read_point(d, c, self.tmpl, JAX)
                                     for d, c in zip(self.run_dirs, self.configs, strict=True)]
        steps = sorted({p.counters.step for p in points})
        if len(steps) != 1:
            raise CheckpointError(f"the runs' newest checkpoints are at different steps {steps}; "
                                  "delete the newer ones to resume together")
        check_not_finished(self.run_dirs, self.base.total_steps, steps[0], self.root)
        for run_dir, point in zip(self.run_dirs, points, strict=True):
            commit_point(run_dir, point)
        self.last_saved = [p.path for p in points]
        trees, counters = [p.tree for p in points], [p.counters for p in points]
        carry = Carry(
            train=jax.tree.map(_stack, *[t["state"] for t in trees]),
            action=_stack(*[t["action"] for t in trees]),
            env=jax.tree.map(_stack, *[t["env"]["state"] for t in trees]),
            obs=_stack(*[t["obs"] for t in trees]),
            env_key=_stack(*[t["env"]["key"] for t in trees]),
            ep_return=jnp.asarray(np.asarray([c.ep_return for c in counters], np.float32)),
            ep_len=jnp.asarray(np.asarray([c.ep_len for c in counters], np.int32)))
        return carry, steps[0], counters

    def segment_fn(self, length: int, do_eval: bool):
        """The compiled call of one segment (and its evaluation), compiled once per shape."""
        if (length, do_eval) not in self.compiled:
            runner = self.runner

            def seg(c):
                c, out = runner.advance(c, length)
                return c, out, runner.evaluate(runner.ts.agent.policy_of(c.train.agent)) if do_eval else None

            t0 = time.perf_counter()
            self.compiled[length, do_eval] = jax.jit(jax.vmap(seg), donate_argnums=0,
                                                     out_shardings=self.sharding).lower(self.carry).compile()
            self.timing["compile_seconds"] += time.perf_counter() - t0
        return self.compiled[length, do_eval]

    def train(self, bar: Progress, resume: bool, on_segment) -> list[dict[str, Any]]:
        base = self.base
        with contextlib.ExitStack() as stack:
            self.logs = [stack.enter_context(RunLog(d)) for d in self.run_dirs]
            signals = stack.enter_context(StopSignals())
            stack.callback(bar.stop)
            self.bar = bar
            if resume and not self.quiet:
                bar.log(f"resuming {len(self.configs)} runs in {self.root} from step {self.step}")
            if not resume and base.eval_every:
                self.write_eval(0, self.evaluate_all(self.policies()))
            saved_at, host = self.step, None
            for end, length, do_eval in segments(base, self.step):
                host, ev = self.run_segment(end, length, do_eval, on_segment)
                last = end == base.total_steps
                on_grid = bool(base.eval_every) and end % base.eval_every == 0
                if do_eval and on_grid:
                    self.write_eval(end, ev)
                due = base.checkpoint_every and end // base.checkpoint_every > saved_at // base.checkpoint_every
                if due or last or signals.signum:
                    self.save(host, end)
                    saved_at = end
                if signals.signum and not last:
                    raise TrainingInterrupted(signals.signum, end, self.last_saved[0], self.root)
                if last and not on_grid:  # after the checkpoint: a resume to more steps drops it
                    self.write_eval(end, ev)
            evals = self.counters[0].evals
            if not evals or evals[-1]["step"] != base.total_steps:
                # Resumed after the last checkpoint: the final evaluation it dropped.
                self.write_eval(base.total_steps, self.evaluate_all(self.policies()))
        return self.finish(host if host is not None else jax.tree.map(np.array, self.carry))

    def policies(self):
        return self.runner.ts.agent.policy_of(self.carry.train.agent)

    def run_segment(self, end: int, length: int, do_eval: bool, on_segment):
        """One compiled segment to env step ``end``, its health check and records."""
        fn = self.segment_fn(length, do_eval)
        t0 = time.perf_counter()
        self.carry, out, ev = fn(self.carry)
        host = jax.tree.map(np.array, self.carry)  # a copy: the next call donates carry
        out = jax.tree.map(np.asarray, out)
        self.timing["segment_seconds"] += time.perf_counter() - t0
        self.timing["steps"] += length
        for i, name in enumerate(self.names):
            check_health(_row(host.train, i), end, self.last_saved[i], run=name)
        self.write_steps(out, end - length)
        if on_segment is not None:
            on_segment(end)
        rate = self.timing["steps"] * len(self.configs) / max(self.timing["segment_seconds"], 1e-9)
        self.bar.update(end, rate=rate, ret=float(np.mean(out.episode_return[out.done]))
                        if out.done.any() else float("nan"))
        self.step = end
        return host, ev

    def eval_record(self, ev, i: int) -> dict[str, float]:
        """Run ``i``'s evaluation with ``evaluation.evaluate``'s fields (less ``returns``)."""
        returns = np.asarray(ev.returns[i], np.float64)
        record = {"mean_return": float(returns.mean()), "std_return": float(returns.std()),
                  "mean_length": float(np.mean(np.asarray(ev.lengths[i])))}
        for name in self.runner.env.spec.extra_metrics:  # the spec's order
            record[name] = float(np.mean(np.asarray(ev.extras[name][i])))
        return record

    def write_eval(self, step: int, ev) -> None:
        for i, (log, counters) in enumerate(zip(self.logs, self.counters, strict=True)):
            record = self.eval_record(ev, i)
            log.write("eval", step=step, **record)
            counters.evals.append({"step": step, **record})
        mean = float(np.mean(np.asarray(ev.returns)))
        self.bar.update(step, ev=mean)
        if not self.quiet:
            self.bar.log(f"step {step:>7d}  eval return, mean of {len(self.logs)} runs {mean:8.1f}")

    def write_steps(self, out, begin: int) -> None:
        """Episode and train records of one segment, in the host loop's order; an episode
        ends where the environment said so (``out.done``)."""
        length, log_every = out.done.shape[1], self.base.log_every
        for i, (log, c) in enumerate(zip(self.logs, self.counters, strict=True)):
            for k in range(length):
                t = begin + k + 1
                if out.done[i, k]:
                    c.episode += 1
                    log.write("episode", episode=c.episode, step=t,
                              **{"return": float(out.episode_return[i, k])},
                              length=int(out.episode_length[i, k]))
                if t % log_every == 0:
                    log.write("train", step=t, updates=int(out.updates[i, k]),
                              **{f: float(getattr(out, f)[i, k]) for f in LOSS_FIELDS})

    def save(self, host: Carry, step: int) -> None:
        seconds = self.timing["segment_seconds"]
        for i, (log, run_dir, config, c) in enumerate(
                zip(self.logs, self.run_dirs, self.configs, self.counters, strict=True)):
            log.sync()
            c.step, c.ep_return, c.ep_len = step, float(host.ep_return[i]), int(host.ep_len[i])
            tree = {"state": _row(host.train, i), "action": host.action[i], "obs": host.obs[i],
                    "env": {"state": _row(host.env, i), "key": host.env_key[i]}}
            counters = Counters(c.step, c.episode, c.ep_return, c.ep_len, c.evals,
                                c.train_seconds + seconds)
            self.last_saved[i] = save_payload(run_dir / CHECKPOINT_DIR, config, tree, counters,
                                              None, log.position())

    def finish(self, host: Carry) -> list[dict[str, Any]]:
        """Gymnasium evaluation of each final policy, then each run's final outputs."""
        act = jax.jit(self.runner.ts.agent.act)
        runs, timing = len(self.configs), self.timing
        rate = timing["steps"] * runs / timing["segment_seconds"] if timing["segment_seconds"] else None
        results = []
        for i, (config, run_dir, c) in enumerate(zip(self.configs, self.run_dirs, self.counters, strict=True)):
            params = _row(self.runner.ts.agent.policy_of(host.train.agent), i)
            final = {"step": config.total_steps,
                     **evaluate(lambda o, p=params: act(p, o), config.env_id, config.eval_episodes,
                                config.eval_seed)}
            final = write_outputs(run_dir, final, c.evals, {
                "runs_in_call": runs, "compile_seconds": timing["compile_seconds"],
                "segment_seconds": timing["segment_seconds"], "aggregate_steps_per_second": rate,
                "steps_per_second": rate / runs if rate else None,
                "note": "on-device: all runs of the batch advance in one call per segment; "
                        "compile time apart; of the last part only when the runs were resumed",
            }, extra={"device_mean_return": c.evals[-1]["mean_return"]})
            results.append({**final, "run_dir": str(run_dir),
                            "steps_per_second": rate / runs if rate else None})
        return results
