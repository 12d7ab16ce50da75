"""One chunk of an on-device batch (``batch_chunks``), for ``chunk_loop``: its device
carry, each run's counters, records, checkpoints and outputs (``run`` package), and the
marking of a run that diverges while the others go on; and what a batch's chunks share."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.checkpoint import CheckpointError
from ddpg_jax.config import Config
from ddpg_jax.console import Progress
from ddpg_jax.envs import jax_env_template
from ddpg_jax.evaluation import evaluate
from ddpg_jax.ondevice.batch import membership
from ddpg_jax.ondevice.scan import Carry, runs_sharding, seed_keys
from ddpg_jax.run.files import write_batch, write_config, write_outputs
from ddpg_jax.run.health import diverged_message, divergence, write_diverged
from ddpg_jax.run.payload import JAX, Counters, save_payload, template
from ddpg_jax.run.resume import ResumePoint, commit_point, read_point
from ddpg_jax.run.rundir import CHECKPOINT_DIR, prepare_run_dir
from ddpg_jax.runlog import RunLog
from ddpg_jax.train_step import LOSS_FIELDS, RUNS_AXIS


def _stack(*xs) -> jax.Array:
    return jnp.asarray(np.stack(xs))


def _row(tree: Any, i: int) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


class Shared:
    """What the chunks of one batch share: the runner, the compiled segments (one per
    chunk size and segment shape), the jitted evaluation, initialisation and policy, and
    the batch's timing."""

    def __init__(self, runner, runs: int, vary_hyperparams: bool):
        self.runner, self.runs = runner, runs
        self.compiled: dict[tuple[int, int, bool], Any] = {}
        self.evaluate_all = jax.jit(jax.vmap(runner.evaluate))
        self.init = jax.jit(jax.vmap(runner.init, in_axes=(0, 0 if vary_hyperparams else None)))
        self.act = jax.jit(runner.ts.agent.act)
        self.timing = {"compile_seconds": 0.0, "segment_seconds": 0.0, "run_steps": 0}

    def rate(self) -> float | None:
        """Aggregate env steps/s of the batch's segments so far (all chunks)."""
        seconds = self.timing["segment_seconds"]
        return self.timing["run_steps"] / seconds if seconds else None


class BatchLoop:
    """One chunk of a batch (``batch_chunks.chunks``): the runs that advance in one
    compiled call, their device carry, each run's counters and files. ``chunk_loop``
    drives a batch's chunks segment by segment."""

    def __init__(self, configs: list[Config], shared: Shared, root: Path, names: list[str],
                 quiet: bool, hyperparams: Any = None, runs: list[dict[str, Any]] | None = None):
        self.configs, self.base, self.shared, self.root, self.names = configs, configs[0], shared, root, names
        self.runner = shared.runner
        self.run_dirs = [root / name for name in names]
        self.quiet, self.hyperparams = quiet, hyperparams
        self.runs = runs if runs is not None else membership(configs, names)
        self.sharding = runs_sharding(len(configs))
        spec = self.runner.env.spec
        self.tmpl = template(self.runner.ts, spec.obs_dim, spec.act_dim, jax_env_template(self.runner.env))
        self.last_saved: list[Path | None] = [None] * len(configs)
        self.diverged: dict[int, str] = {}  # run index -> what happened
        self.step = 0

    def live(self) -> list[int]:
        """The runs that have not diverged."""
        return [i for i in range(len(self.names)) if i not in self.diverged]

    def start(self, resume: bool, overwrite: bool) -> None:
        """The chunk's first carry (new runs, or the checkpoints ``read_points`` read), its
        step and each run's counters; writes each ``config.json`` and ``batch.json``."""
        if resume:
            self.carry, self.step, self.counters = self.load()
        else:
            for run_dir in self.run_dirs:
                prepare_run_dir(run_dir, overwrite)
            self.carry = self.shared.init(seed_keys([c.seed for c in self.configs]), self.hyperparams)
            self.step, self.counters = 0, [Counters() for _ in self.configs]
        if self.sharding is not None:
            self.carry = jax.device_put(self.carry, self.sharding)
        devices = 1 if self.sharding is None else len(self.sharding.mesh.devices)
        for run_dir, config, name in zip(self.run_dirs, self.configs, self.names, strict=True):
            write_config(run_dir, config)
            write_batch(run_dir, name, self.runs, self.step, devices=devices)

    def read_points(self) -> int:
        """Reads and checks every run's newest checkpoint, changing nothing yet; returns
        their step.

        Raises:
          CheckpointError: a bad checkpoint, or the runs' newest are at different steps.
        """
        self.points: list[ResumePoint] = [read_point(d, c, self.tmpl, JAX)
                                          for d, c in zip(self.run_dirs, self.configs, strict=True)]
        steps = sorted({p.counters.step for p in self.points})
        if len(steps) != 1:
            raise CheckpointError(f"the runs' newest checkpoints are at different steps {steps}; "
                                  "delete the newer ones to resume together")
        return steps[0]

    def load(self) -> tuple[Carry, int, list[Counters]]:
        """Cuts each run's metrics files back to the checkpoint ``read_points`` read: the
        carry, the step, the counters."""
        points = self.points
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
        return carry, points[0].counters.step, counters

    def segment_fn(self, length: int, do_eval: bool):
        """The compiled call of one segment (and its evaluation), compiled once per chunk
        size and shape."""
        key = (len(self.configs), length, do_eval)
        shared = self.shared
        if key not in shared.compiled:
            runner = self.runner

            def seg(c):
                c, out = runner.advance(c, length)
                return c, out, runner.evaluate(runner.ts.agent.policy_of(c.train.agent)) if do_eval else None

            t0 = time.perf_counter()
            shared.compiled[key] = jax.jit(jax.vmap(seg, axis_name=RUNS_AXIS), donate_argnums=0,
                                           out_shardings=self.sharding).lower(self.carry).compile()
            shared.timing["compile_seconds"] += time.perf_counter() - t0
        return shared.compiled[key]

    def open_logs(self, stack: contextlib.ExitStack, bar: Progress) -> None:
        self.logs = [stack.enter_context(RunLog(d)) for d in self.run_dirs]
        self.bar = bar

    def check_runs(self, host: Carry, step: int) -> None:
        """Marks each run that went non-finite (``diverged.json``)."""
        for i in self.live():
            found = divergence(_row(host.train, i), step)
            if found is None:
                continue
            where, what = found
            self.logs[i].flush()
            write_diverged(self.run_dirs[i], where, what, step, self.last_saved[i])
            self.diverged[i] = diverged_message(where, what, self.last_saved[i], self.names[i])
            if not self.quiet:
                self.bar.log(f"{self.diverged[i]}; the batch's other runs go on")

    def policies(self):
        return self.runner.ts.agent.policy_of(self.carry.train.agent)

    def run_segment(self, end: int, length: int, do_eval: bool):
        """One compiled segment to env step ``end``, its health check and records: the
        carry on the host, the evaluation (or None) and the segment's outputs."""
        fn = self.segment_fn(length, do_eval)
        t0 = time.perf_counter()
        self.carry, out, ev = fn(self.carry)
        host = jax.tree.map(np.array, self.carry)  # a copy: the next call donates carry
        out = jax.tree.map(np.asarray, out)
        self.shared.timing["segment_seconds"] += time.perf_counter() - t0
        self.shared.timing["run_steps"] += length * len(self.configs)
        self.check_runs(host, end)
        self.write_steps(out, end - length)
        self.step = end
        return host, ev, out

    def eval_record(self, ev, i: int) -> dict[str, float]:
        """Run ``i``'s evaluation with ``evaluation.evaluate``'s fields (less ``returns``)."""
        returns = np.asarray(ev.returns[i], np.float64)
        record = {"mean_return": float(returns.mean()), "std_return": float(returns.std()),
                  "mean_length": float(np.mean(np.asarray(ev.lengths[i])))}
        for name in self.runner.env.spec.extra_metrics:  # the spec's order
            record[name] = float(jnp.mean(ev.extras[name][i]))  # in the run's dtype, by XLA
        return record

    def write_eval(self, step: int, ev) -> list[float]:
        """Each live run's evaluation record at ``step``; returns their mean returns."""
        means = []
        for i in self.live():
            record = self.eval_record(ev, i)
            self.logs[i].write("eval", step=step, **record)
            self.counters[i].evals.append({"step": step, **record})
            means.append(record["mean_return"])
        return means

    def write_steps(self, out, begin: int) -> None:
        """Episode and train records of one segment, in the host loop's order; an episode
        ends where the environment said so (``out.done``)."""
        length, log_every = out.done.shape[1], self.base.log_every
        for i in self.live():
            log, c = self.logs[i], self.counters[i]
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
        seconds = self.shared.timing["segment_seconds"]
        for i in self.live():
            log, run_dir, config, c = self.logs[i], self.run_dirs[i], self.configs[i], self.counters[i]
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
        act, timing, runs, rate = self.shared.act, self.shared.timing, self.shared.runs, self.shared.rate()
        results = []
        for i in self.live():
            config, run_dir, c = self.configs[i], self.run_dirs[i], self.counters[i]
            params = _row(self.runner.ts.agent.policy_of(host.train.agent), i)
            final = {"step": config.total_steps,
                     **evaluate(lambda o, p=params: act(p, o), config.gym_id, config.eval_episodes,
                                config.eval_seed)}
            final = write_outputs(run_dir, final, c.evals, {
                "runs_in_call": len(self.configs), "runs_in_batch": runs,
                "compile_seconds": timing["compile_seconds"],
                "segment_seconds": timing["segment_seconds"], "aggregate_steps_per_second": rate,
                "steps_per_second": rate / runs if rate else None,
                "note": "on-device: the runs of each chunk of the batch advance in one call per "
                        "segment, the chunks in turn; aggregate over the whole batch; compile "
                        "time apart; of the last part only when the runs were resumed",
            }, extra={"device_mean_return": c.evals[-1]["mean_return"]})
            results.append({**final, "run_dir": str(run_dir),
                            "steps_per_second": rate / runs if rate else None})
        return results
