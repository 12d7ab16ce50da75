"""The loop over one batch's segments on the device, for ``driver.train_runs``: the
device carry, each run's counters, records, checkpoints and outputs (``run`` package),
and the marking of a run that diverges while the others go on."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.atomic import write_atomic
from ddpg_jax.checkpoint import CheckpointError
from ddpg_jax.config import Config
from ddpg_jax.console import Progress, StopSignals
from ddpg_jax.envs import jax_env_template
from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted
from ddpg_jax.evaluation import evaluate
from ddpg_jax.ondevice.batch import membership, stacked_hyperparams
from ddpg_jax.ondevice.scan import Carry, runs_sharding, seed_keys, segments
from ddpg_jax.run.files import write_batch, write_config, write_outputs
from ddpg_jax.run.health import ADVICE, diverged_message, divergence, write_diverged
from ddpg_jax.run.payload import JAX, Counters, save_payload, template
from ddpg_jax.run.resume import ResumePoint, commit_point, read_point
from ddpg_jax.run.rule import check_not_finished
from ddpg_jax.run.rundir import CHECKPOINT_DIR, prepare_run_dir
from ddpg_jax.runlog import RunLog
from ddpg_jax.train_step import LOSS_FIELDS

MANIFEST = "ondevice.json"


def _stack(*xs) -> jax.Array:
    return jnp.asarray(np.stack(xs))


def _row(tree: Any, i: int) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


class BatchLoop:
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
        self.diverged: dict[int, str] = {}  # run index -> what happened

    def live(self) -> list[int]:
        """The runs that have not diverged."""
        return [i for i in range(len(self.names)) if i not in self.diverged]

    def start(self, resume: bool, overwrite: bool, manifest: bool) -> None:
        """The batch's first carry (new runs, or their newest checkpoints), its step and
        each run's counters; writes each ``config.json``, ``batch.json`` and the manifest."""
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
        runs = membership(self.configs, self.names)
        for run_dir, config, name in zip(self.run_dirs, self.configs, self.names, strict=True):
            write_config(run_dir, config)
            write_batch(run_dir, name, runs, self.step)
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
                    raise TrainingInterrupted(signals.signum, end, self.last_saved[self.live()[0]],
                                              self.root)
                if last and not on_grid:  # after the checkpoint: a resume to more steps drops it
                    self.write_eval(end, ev)
            evals = self.counters[self.live()[0]].evals
            if not evals or evals[-1]["step"] != base.total_steps:
                # Resumed after the last checkpoint: the final evaluation it dropped.
                self.write_eval(base.total_steps, self.evaluate_all(self.policies()))
            if signals.signum:  # in the last segment: stop before the outputs, as the host loop
                raise TrainingInterrupted(signals.signum, self.step, self.last_saved[self.live()[0]],
                                          self.root)
        results = self.finish(host if host is not None else jax.tree.map(np.array, self.carry))
        if self.diverged:
            raise TrainingDiverged(self.diverged_text())
        return results

    def check_runs(self, host: Carry, step: int) -> None:
        """Marks each run that went non-finite; raises once every run has."""
        for i in self.live():
            found = divergence(_row(host.train, i), step)
            if found is None:
                continue
            where, what = found
            self.logs[i].flush()
            write_diverged(self.run_dirs[i], where, what, step, self.last_saved[i])
            self.diverged[i] = diverged_message(where, what, self.last_saved[i], self.names[i])
            if not self.quiet and len(self.diverged) < len(self.names):
                self.bar.log(f"{self.diverged[i]}; the batch's other runs go on")
        if len(self.diverged) == len(self.names):
            raise TrainingDiverged(self.diverged_text())

    def diverged_text(self) -> str:
        runs = "; ".join(self.diverged[i] for i in sorted(self.diverged))
        others = len(self.names) - len(self.diverged)
        went_on = f"; the batch's other {others} runs trained to the end" if others else ""
        return f"{runs}{went_on} (each diverged run says where in its diverged.json; {ADVICE})"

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
        self.check_runs(host, end)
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
            record[name] = float(jnp.mean(ev.extras[name][i]))  # in the run's dtype, by XLA
        return record

    def write_eval(self, step: int, ev) -> None:
        live = self.live()
        for i in live:
            record = self.eval_record(ev, i)
            self.logs[i].write("eval", step=step, **record)
            self.counters[i].evals.append({"step": step, **record})
        mean = float(np.mean(np.asarray(ev.returns)[live]))
        self.bar.update(step, ev=mean)
        if not self.quiet:
            self.bar.log(f"step {step:>7d}  eval return, mean of {len(live)} runs {mean:8.1f}")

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
        seconds = self.timing["segment_seconds"]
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
        act = jax.jit(self.runner.ts.agent.act)
        runs, timing = len(self.configs), self.timing
        rate = timing["steps"] * runs / timing["segment_seconds"] if timing["segment_seconds"] else None
        results = []
        for i in self.live():
            config, run_dir, c = self.configs[i], self.run_dirs[i], self.counters[i]
            params = _row(self.runner.ts.agent.policy_of(host.train.agent), i)
            final = {"step": config.total_steps,
                     **evaluate(lambda o, p=params: act(p, o), config.gym_id, config.eval_episodes,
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
