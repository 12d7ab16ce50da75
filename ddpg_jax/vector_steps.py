"""The steps of the host vector loop (``vector_loop.train_vector``): one vector-env step
for every run and, per chunk of runs (``batch_chunks``), one jitted, vmapped train step;
each run's records, evaluations, health, checkpoints and final outputs through the ``run``
package."""

from __future__ import annotations

import contextlib
import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ddpg_jax.checkpoint import checkpoint_path
from ddpg_jax.config import Config
from ddpg_jax.console import Progress, StopSignals
from ddpg_jax.envs import EnvSpec, scale_action
from ddpg_jax.envs.vector_env import final_observations
from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted
from ddpg_jax.evaluation import evaluate
from ddpg_jax.run.files import write_outputs
from ddpg_jax.run.health import ADVICE, diverged_message, divergence, write_diverged
from ddpg_jax.run.payload import Counters, save_payload
from ddpg_jax.run.rundir import CHECKPOINT_DIR
from ddpg_jax.runlog import RunLog
from ddpg_jax.tracking import make_tracker
from ddpg_jax.train_step import LOSS_FIELDS, RUNS_AXIS, EnvTransition, TrainStep


def _row(tree: Any, i: int | slice) -> Any:
    return jax.tree.map(lambda x: x[i], tree)


class VectorRuns:
    """The runs of one host vector batch: the stacked device state of each chunk, the
    vector env, each run's counters and files.

    The chunks (``parts``, consecutive slices of the runs) advance in one vmapped call
    each, their runs axis sharded over the host devices where it divides
    (``shardings``, ``ondevice.scan.runs_sharding`` of each); a run's numbers depend on
    its chunk's runs only."""

    def __init__(self, configs: list[Config], names: list[str], run_dirs: list[Path], root: Path,
                 ts: TrainStep, spec: EnvSpec, envs, quiet: bool, track: str | None,
                 parts: list[slice], shardings: list):
        self.configs, self.base, self.names, self.run_dirs, self.root = configs, configs[0], names, run_dirs, root
        self.ts, self.spec, self.envs, self.quiet, self.track = ts, spec, envs, quiet, track
        self.parts, self.dtype = parts, np.dtype(ts.agent.dtype)
        self.shardings = shardings  # each chunk's runs axis over the host devices, or None
        self.chunk_of = [(k, i - p.start) for k, p in enumerate(parts) for i in range(p.start, p.stop)]
        self.step_fns = self._per_chunk(ts.step)
        self.act = jax.jit(ts.agent.act)
        self.diverged: dict[int, str] = {}
        self.timing = {"loop_seconds": 0.0, "eval_seconds": 0.0, "first_step_seconds": 0.0}

    def begin(self, states, obs: np.ndarray) -> None:
        """New runs: the first observations (the seeded resets) and actions."""
        self.counters = [Counters() for _ in self.configs]
        self.last_saved: list[Path | None] = [None] * len(self.configs)
        self.step, self.start_step, self.obs, self.fresh = 0, 0, np.asarray(obs), True
        out = [first(self._placed(_row(states, p), k), self.obs[p])
               for k, (first, p) in enumerate(zip(self._per_chunk(self.ts.first_action), self.parts))]
        self.states, self.actions = [o[0] for o in out], [o[1] for o in out]

    def resume_from(self, states, actions, obs, step, counters, last_saved) -> None:
        self.states = [self._placed(_row(states, p), k) for k, p in enumerate(self.parts)]
        self.actions, self.obs = [actions[p] for p in self.parts], obs
        self.step, self.counters, self.last_saved, self.fresh = step, counters, list(last_saved), False
        self.start_step = step

    def _per_chunk(self, fn) -> list:
        """``fn`` vmapped and jitted for each chunk (one compilation per chunk size), its
        first argument donated and its outputs placed as the chunk's runs are."""
        by_size: dict[int, Any] = {}
        for p, sharding in zip(self.parts, self.shardings, strict=True):
            n = p.stop - p.start
            if n not in by_size:
                by_size[n] = jax.jit(jax.vmap(fn, axis_name=RUNS_AXIS), donate_argnums=0, out_shardings=sharding)
        return [by_size[p.stop - p.start] for p in self.parts]

    def _placed(self, tree, k: int):
        sharding = self.shardings[k]
        return tree if sharding is None else jax.device_put(tree, sharding)

    def action(self) -> np.ndarray:
        """Every run's next action ``[R, act_dim]`` (waits for the chunks' calls)."""
        return np.concatenate([np.asarray(a) for a in self.actions])

    def live(self) -> list[int]:
        return [i for i in range(len(self.names)) if i not in self.diverged]

    def train(self, bar: Progress) -> list[dict[str, Any]]:
        base = self.base
        with contextlib.ExitStack() as stack:
            self.logs = [stack.enter_context(RunLog(d, make_tracker(self.track, d))) for d in self.run_dirs]
            signals = stack.enter_context(StopSignals())
            stack.callback(bar.stop)
            self.bar = bar
            if self.fresh and base.eval_every:
                self.evaluate(0)
            elif not self.fresh and not self.quiet:
                bar.log(f"resuming {len(self.names)} runs in {self.root} from step {self.step}")
            self.t0 = t0 = time.perf_counter()
            self.run_steps(signals, t0)
            self.action()
            self.timing["loop_seconds"] = time.perf_counter() - t0
            self.check_runs(self.step)
            if any(self.last_saved[i] != checkpoint_path(self.run_dirs[i] / CHECKPOINT_DIR, self.step)
                   for i in self.live()):
                self.save()
            evals = self.counters[self.live()[0]].evals
            if not evals or evals[-1]["step"] != base.total_steps:
                self.evaluate(base.total_steps)
            if signals.signum:
                raise TrainingInterrupted(signals.signum, self.step, self.last_saved[self.live()[0]], self.root)
        results = self.finish()
        if self.diverged:
            raise TrainingDiverged(self.diverged_text())
        return results

    def run_steps(self, signals: StopSignals, t0: float) -> None:
        """Steps to ``total_steps``, checkpointing on schedule and on a stop signal (mid-
        episode too: an environment whose state cannot be read out is replayed from its
        episode's reset, ``RunEnv.snapshot``)."""
        every, start = self.base.checkpoint_every, self.step
        while self.step < self.base.total_steps:
            self.advance()
            if self.step == start + 1:
                self.action()
                self.timing["first_step_seconds"] = time.perf_counter() - t0
            if (every and self.step % every == 0) or signals.signum:
                self.check_runs(self.step)
                self.save()
                if signals.signum:
                    raise TrainingInterrupted(signals.signum, self.step,
                                              self.last_saved[self.live()[0]], self.root)

    def advance(self) -> None:
        """One env step of every run and one call of the vmapped train step per chunk."""
        self.step += 1
        t, base = self.step, self.base
        a = self.action()
        sent = scale_action(a, self.spec.action_low, self.spec.action_high)
        for i in self.diverged:  # a diverged run's env steps on with a neutral action
            sent[i] = scale_action(np.zeros_like(a[i]), self.spec.action_low, self.spec.action_high)
        next_obs, reward, terminated, truncated, info = self.envs.step(sent)
        done = terminated | truncated
        final = final_observations(next_obs, done, info)
        d = self.dtype
        transition = EnvTransition(self.obs.astype(d), a.astype(d), reward.astype(d), final.astype(d),
                                   terminated.astype(d), truncated.astype(d))
        obs32 = next_obs.astype(np.float32)
        out = [step(state, _row(transition, p), obs32[p])
               for step, state, p in zip(self.step_fns, self.states, self.parts, strict=True)]
        self.states, self.actions = [o[0] for o in out], [o[1] for o in out]
        self.obs = next_obs
        logged = t % base.log_every == 0
        if logged:
            updates = np.concatenate([np.asarray(s.agent.step) for s in self.states])
            loss = {k: np.concatenate([np.asarray(getattr(o[2], k)) for o in out]) for k in LOSS_FIELDS}
        ended = []
        for i in self.live():
            c, log = self.counters[i], self.logs[i]
            c.step, c.ep_return, c.ep_len = t, c.ep_return + float(reward[i]), c.ep_len + 1
            if done[i]:
                c.episode += 1
                log.write("episode", episode=c.episode, step=t, **{"return": c.ep_return}, length=c.ep_len)
                ended.append(c.ep_return)
                c.ep_return, c.ep_len = 0.0, 0
            if logged:
                log.write("train", step=t, updates=int(updates[i]), **{k: float(v[i]) for k, v in loss.items()})
        if ended:
            self.bar.update(t, ret=float(np.mean(ended)))
        if logged:
            self.check_runs(t)
        if base.eval_every and t % base.eval_every == 0:
            self.check_runs(t)
            self.evaluate(t)
            for log in self.logs:
                log.flush()

    def evaluate(self, step: int) -> None:
        """Each live run's deterministic evaluation, as its single run makes it."""
        t0 = time.perf_counter()
        policies = [self.ts.agent.policy_of(s.agent) for s in self.states]
        means = []
        for i in self.live():
            k, j = self.chunk_of[i]
            config, params = self.configs[i], _row(policies[k], j)
            result = evaluate(lambda o, p=params: self.act(p, o), config.gym_id, config.eval_episodes,
                              config.eval_seed)
            self.logs[i].write("eval", step=step, **{k: v for k, v in result.items() if k != "returns"})
            self.counters[i].evals.append({"step": step, **result})
            means.append(result["mean_return"])
        self.bar.update(step, ev=float(np.mean(means)))
        if not self.quiet:
            self.bar.log(f"step {step:>7d}  eval return, mean of {len(means)} runs {np.mean(means):8.1f}")
        self.timing["eval_seconds"] += time.perf_counter() - t0

    def check_runs(self, step: int) -> None:
        """Marks each run that went non-finite (its records stop); raises once all have."""
        host = [jax.tree.map(np.asarray, s) for s in self.states]  # zero-copy on CPU
        for i in self.live():
            k, j = self.chunk_of[i]
            found = divergence(_row(host[k], j), step)
            if found is None:
                continue
            self.logs[i].flush()
            write_diverged(self.run_dirs[i], *found, step, self.last_saved[i])
            self.diverged[i] = diverged_message(*found, self.last_saved[i], self.names[i])
            if not self.quiet and self.live():
                self.bar.log(f"{self.diverged[i]}; the batch's other runs go on")
        if not self.live():
            raise TrainingDiverged(self.diverged_text())

    def diverged_text(self) -> str:
        runs = "; ".join(self.diverged[i] for i in sorted(self.diverged))
        others = len(self.names) - len(self.diverged)
        went_on = f"; the batch's other {others} runs trained to the end" if others else ""
        return f"{runs}{went_on} (each diverged run says where in its diverged.json; {ADVICE})"

    def save(self) -> None:
        """Each live run's checkpoint of this step (``run.save_payload``)."""
        snapshots = self.envs.call("snapshot")
        seconds = time.perf_counter() - self.t0
        host = [jax.tree.map(np.asarray, (s, a)) for s, a in zip(self.states, self.actions, strict=True)]
        for i in self.live():
            self.logs[i].sync()
            c, (k, j) = self.counters[i], self.chunk_of[i]
            counters = dataclasses.replace(c, train_seconds=c.train_seconds + seconds)
            tree = {"state": _row(host[k][0], j), "action": host[k][1][j], "obs": self.obs[i]}
            self.last_saved[i] = save_payload(self.run_dirs[i] / CHECKPOINT_DIR, self.configs[i], tree,
                                              counters, snapshots[i], self.logs[i].position())

    def finish(self) -> list[dict[str, Any]]:
        """Each live run's ``eval.json``, ``rewards.png`` and ``timing.json``."""
        timing, runs = self.timing, len(self.names)
        steady = timing["loop_seconds"] - timing["eval_seconds"] - timing["first_step_seconds"]
        done = self.step - self.start_step
        rate = (done - 1) * runs / steady if done > 1 and steady > 0 else None
        results = []
        for i in self.live():
            c, part = self.counters[i], self.parts[self.chunk_of[i][0]]
            record = {**timing, "runs_in_batch": runs, "runs_in_call": part.stop - part.start,
                      "chunks": len(self.parts), "aggregate_steps_per_second": rate,
                      "steps_per_second": rate / runs if rate else None,
                      "loop_seconds_all_parts": c.train_seconds + timing["loop_seconds"],
                      "note": "host vector loop: all runs advance together, one vmapped call per "
                              "chunk and env step; aggregate over the batch; steps_per_second per "
                              "run after the first (compiling) step, evaluations excluded; of the "
                              "last part only when resumed"}
            final = write_outputs(self.run_dirs[i], c.evals[-1], c.evals, record)
            results.append({**final, "run_dir": str(self.run_dirs[i]),
                            "steps_per_second": record["steps_per_second"]})
        return results
