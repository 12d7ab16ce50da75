"""The host loop: a real Gymnasium environment driven by the fused train step.

Numpy lives at the edge: each environment step costs one jitted call, which adds the
transition, learns, and returns the next action. The loop steps the environment
(``envs.step_env``), writes metrics, evaluates, and keeps the run recoverable:

- every ``checkpoint_every`` steps, at the end, and on SIGINT/SIGTERM it writes a
  checkpoint (``run.save_payload``) of everything that determines the rest of the run;
- ``train(..., resume=True)`` continues from the newest checkpoint (``run.read_point``
  checks it under the one resume rule, ``run.commit_point`` cuts the metrics files back to
  it), so that a stopped and resumed run writes the same files and parameters, bit for
  bit, as one that never stopped;
- the device state records the first step at which a loss or the action went
  non-finite; the loop reads it (``run.check_health``, with a check of the parameters)
  where it syncs anyway, at logging, evaluation and checkpoint points, and stops before a
  bad state is saved.

The run directory, its files and the checkpoint payload are the ``run`` package's, shared
with the on-device loop.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.checkpoint import checkpoint_path
from ddpg_jax.config import Config
from ddpg_jax.console import Progress, StopSignals
from ddpg_jax.demos import FIELDS as DEMO_FIELDS
from ddpg_jax.demos import read_demos
from ddpg_jax.envs import (
    EnvSpec,
    EnvStep,
    can_snapshot_mid_episode,
    env_snapshot,
    extra_metrics,
    make_env,
    step_env,
)
from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted
from ddpg_jax.evaluation import evaluate
from ddpg_jax.resources import check_resources
from ddpg_jax.run.files import write_config, write_outputs
from ddpg_jax.run.health import check_health
from ddpg_jax.run.payload import GYMNASIUM, Counters, save_payload, template
from ddpg_jax.run.resume import ResumePoint, commit_point, read_point, restore_gym_env
from ddpg_jax.run.rule import check_not_finished
from ddpg_jax.run.rundir import CHECKPOINT_DIR, default_run_dir, lock_run_dir, prepare_run_dir
from ddpg_jax.runlog import RunLog
from ddpg_jax.tracking import check_tracker_installed, make_tracker
from ddpg_jax.train_step import (
    LOSS_FIELDS,
    EnvTransition,
    TrainStep,
    host_transition,
    jit_train_step,
    train_step_for,
)


def train(
    config: Config,
    run_dir: str | Path | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
    progress: bool | None = None,
    quiet: bool = False,
    track: str | None = None,
    dtype: Any = jnp.float32,
) -> dict[str, Any]:
    """Trains DDPG on ``config.env_id`` and writes the run directory.

    Writes ``config.json``, ``metrics.jsonl`` (episode, loss and evaluation records),
    ``episodes.csv``, ``checkpoints/step-*.npz`` (the newest ``keep_checkpoints``),
    ``eval.json`` (the final evaluation), ``rewards.png`` and ``timing.json`` (wall-clock
    figures, kept apart so the other files are reproducible bit for bit).

    Args:
      config: the run's config.
      run_dir: where to write (default ``runs/{env_id}-seed{seed}``).
      overwrite: replace an earlier run's files in ``run_dir`` (never those of a run that
        is still going: the run directory's lock refuses it).
      resume: continue the run in ``run_dir`` from its newest checkpoint; ``config`` may
        differ from the run's only in ``run.RESUME_MUTABLE`` (e.g. a larger
        ``total_steps``).
      progress: show a progress bar (default: when stderr is a terminal).
      quiet: print nothing (not even the per-evaluation lines).
      track: also mirror the records to a tracker (``"tensorboard"``: event files in
        ``run_dir/tensorboard``); the metrics files are the same either way.
      dtype: the run's float dtype (float64 needs ``jax_enable_x64``; the vector loop's
        parity tests use it).

    Returns:
      The final evaluation (as in ``eval.json``) plus ``steps_per_second``.

    Raises:
      ValueError: a bad config, run directory or checkpoint (``CheckpointError``), or a
        run directory another process is writing (``run.RunDirBusy``).
      TrainingInterrupted: SIGINT/SIGTERM; the checkpoint was written first.
      TrainingDiverged: a non-finite loss, action or parameter; the newest checkpoint is
        the last good one.
    """
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other; allowed: one of them")
    check_tracker_installed(track)
    check_host_loop(config)
    env, spec = make_env(config.gym_id)  # fails early on a bad id or action space
    try:
        check_resources(config, spec)
        demos = read_run_demos(config, spec)  # before anything is written
        run_dir = Path(run_dir or default_run_dir(config))
        ts = train_step_for(config, spec.obs_dim, spec.act_dim, dtype,
                            demo_size=0 if demos is None else len(demos.reward))
        with lock_run_dir(run_dir, create=not resume):  # held until the last file is written
            if resume:
                start = _resume_point(run_dir, config, ts, spec, env)
            else:
                run_dir, start = prepare_run_dir(run_dir, overwrite), None
            write_config(run_dir, config)
            if progress is None:
                progress = sys.stderr.isatty() and not quiet
            run = _Run(config, env, spec, ts, run_dir, start, Progress(
                config.total_steps, progress, start.counters.step if start else 0), quiet, track,
                demos)
            return run.train()
    finally:
        env.close()


def read_run_demos(config: Config, spec: EnvSpec) -> EnvTransition | None:
    """``config.demos``'s transitions, checked against the environment (``demos.read_demos``),
    as the train step's ``EnvTransition`` (None without demos). A resumed run reads the
    file again: its length fixes the buffer's demo part (the items are in the checkpoint)."""
    if not config.demos:
        return None
    data = read_demos(config.demos, config.env_id, spec.obs_dim, spec.act_dim,
                      config.buffer_size - config.n_step)
    return EnvTransition(*(data[name] for name in DEMO_FIELDS))


def check_host_loop(config: Config) -> None:
    """Raises a one-line ``ValueError`` for the fields only the device loop has."""
    for name in ("randomize", "train_obs_noise", "train_latency"):
        if getattr(config, name):
            raise ValueError(f"{name}={getattr(config, name)!r} needs the on-device loop; allowed: "
                             f"--on-device (Pendulum-v1, MountainCarContinuous-v0), or {name} off")


def _resume_point(run_dir: Path, config: Config, ts: TrainStep, spec: EnvSpec, env) -> ResumePoint:
    """The checked newest checkpoint of ``run_dir``, ``env`` put where it was; then (every
    check passed) the metrics files cut back to it. A run that stopped after its last
    checkpoint, in its final evaluation or outputs, resumes to finish them."""
    point = read_point(run_dir, config, template(ts, spec.obs_dim, spec.act_dim), GYMNASIUM)
    restore_gym_env(point, env, config.seed)
    check_not_finished([run_dir], config.total_steps, point.counters.step, run_dir)
    commit_point(run_dir, point)
    return point


def _advance(step_fn, state, obs: np.ndarray, action: np.ndarray, out: EnvStep, dtype=np.float32):
    """The one call into the train step: the transition ``(obs, action, out)`` in the
    run's ``dtype`` and the observation the next action is for, as numpy arrays. Returns
    ``(state, next action, StepInfo)``."""
    transition = host_transition(obs, action, out.reward, out.next_obs, out.terminated, out.truncated,
                                 dtype)
    return step_fn(state, transition, np.asarray(out.policy_obs, np.float32))


class _Run:
    """One part of a training run (from its start or a checkpoint to ``total_steps``): the
    device state, the next action and its observation, the counters, and the files."""

    def __init__(self, config: Config, env, spec: EnvSpec, ts: TrainStep, run_dir: Path,
                 start: ResumePoint | None, bar: Progress, quiet: bool, track: str | None = None,
                 demos: EnvTransition | None = None):
        self.config, self.env, self.spec, self.ts, self.track = config, env, spec, ts, track
        self.run_dir, self.ckpt_dir, self.bar, self.quiet = run_dir, run_dir / CHECKPOINT_DIR, bar, quiet
        if start is None:
            # One compile instead of hundreds of eager ops (and one cache entry).
            self.state = jax.jit(ts.init)(jax.random.PRNGKey(config.seed))
            if demos is not None:  # the buffer's demo part, before the first step
                self.state = jax.jit(ts.load_demos, donate_argnums=0)(self.state, demos)
            self.action, self.obs = None, None
            self.c, self.last_saved = Counters(), None
        else:
            self.state = jax.device_put(start.tree["state"])
            self.action, self.obs = jnp.asarray(start.tree["action"]), start.tree["obs"]
            self.c, self.last_saved = start.counters, start.path
        self.step_fn = jit_train_step(ts)
        self.dtype = np.dtype(ts.agent.dtype)
        self.first_action = jax.jit(ts.first_action, donate_argnums=0)
        self.act = jax.jit(ts.agent.act)
        self.eval_seconds = 0.0
        self.first_step_seconds = 0.0
        self.start_step = self.c.step
        self.reset_rng: dict[str, Any] | None = None  # np_random before the last reset
        self.t_start = time.perf_counter()

    def elapsed(self) -> float:
        return time.perf_counter() - self.t_start

    def train(self) -> dict[str, Any]:
        with RunLog(self.run_dir, make_tracker(self.track, self.run_dir)) as self.log, StopSignals() as signals, \
                contextlib.ExitStack() as stack:
            stack.callback(self.bar.stop)
            if self.action is None:
                self.begin()
            elif not self.quiet:  # (once the signal handlers are in place)
                self.bar.log(f"resuming {self.run_dir} from {self.last_saved.name} (step {self.c.step})")
            self.run_steps(signals)
            np.asarray(self.action)
            seconds, loop_eval_seconds = self.elapsed(), self.eval_seconds
            self.check_health(self.c.step)
            if self.last_saved != checkpoint_path(self.ckpt_dir, self.c.step):
                # Before the final evaluation: a later --resume to more steps drops it, as a
                # run that never stopped would not have made it.
                self.save(at_episode_start=self.c.ep_len == 0)
            if not self.c.evals or self.c.evals[-1]["step"] != self.config.total_steps:
                self.evaluate(self.config.total_steps)
            if signals.signum:
                raise TrainingInterrupted(signals.signum, self.c.step, self.last_saved, self.run_dir)
        return self.write_outputs(seconds, loop_eval_seconds)

    def begin(self) -> None:
        """A new run: the first reset, the evaluation at step 0 and the first action."""
        self.obs, _ = self.env.reset(seed=self.config.seed)
        self.env.action_space.seed(self.config.seed)
        if self.config.eval_every:
            self.evaluate(0)
        self.state, self.action, _ = self.first_action(self.state, self.obs)
        self.t_start = time.perf_counter()

    def run_steps(self, signals: StopSignals) -> None:
        """Steps to ``total_steps``, checkpointing on schedule and on a stop signal (which
        then raises ``TrainingInterrupted``)."""
        config = self.config
        # After a reset: before it, state is None.
        self.capturable = capturable = can_snapshot_mid_episode(self.env)
        pending = False  # a checkpoint is due; without a capturable state it waits for a reset
        told = False
        while self.c.step < config.total_steps:
            done = self.step()
            t = self.c.step
            if (config.checkpoint_every and t % config.checkpoint_every == 0) or signals.signum:
                pending = True
            if pending and (capturable or done):
                self.check_health(t)
                self.save(at_episode_start=done)
                pending = False
                if signals.signum:
                    raise TrainingInterrupted(signals.signum, t, self.last_saved, self.run_dir)
            elif signals.signum and not told:
                told = True
                self.bar.log("stopping at the end of this episode (this environment's state "
                             "cannot be saved mid-episode); a second signal stops at once")

    def step(self) -> bool:
        """One environment step and train step, with its records; returns whether the
        episode ended."""
        c, config = self.c, self.config
        c.step += 1
        t = c.step
        a = np.asarray(self.action)
        out = step_env(self.env, self.spec, a)
        c.ep_return += out.reward
        c.ep_len += 1
        if out.done and not self.capturable:
            self.reset_rng = out.reset_rng
        self.state, self.action, losses = _advance(self.step_fn, self.state, self.obs, a, out,
                                                   self.dtype)
        if t == self.start_step + 1:  # the first call compiles; keep it out of the steady-state rate
            np.asarray(self.action)
            self.first_step_seconds = self.elapsed()
        self.obs = out.policy_obs
        if out.done:
            c.episode += 1
            self.log.write("episode", episode=c.episode, step=t, **{"return": c.ep_return},
                           length=c.ep_len)
            self.bar.update(t, ret=c.ep_return, rate=(t - self.start_step) / max(self.elapsed(), 1e-9))
            c.ep_return, c.ep_len = 0.0, 0
        if t % config.log_every == 0:
            self.log.write("train", step=t, updates=int(self.state.agent.step),
                           **{k: float(getattr(losses, k)) for k in LOSS_FIELDS})
            self.check_health(t)
        if config.eval_every and t % config.eval_every == 0:
            self.check_health(t)
            self.evaluate(t)
            self.log.flush()
        return out.done

    def policy(self, obs: np.ndarray) -> jax.Array:
        return self.act(self.ts.agent.policy_of(self.state.agent), obs)

    def evaluate(self, step: int) -> None:
        t0 = time.perf_counter()
        config = self.config
        result = evaluate(self.policy, config.gym_id, config.eval_episodes, config.eval_seed)
        self.log.write("eval", step=step, **{k: v for k, v in result.items() if k != "returns"})
        self.c.evals.append({"step": step, **result})
        if not self.quiet:
            extra = "".join(f", {name} {result[name]:.2f}" for name in extra_metrics(config.gym_id))
            self.bar.log(f"step {step:>7d}  eval return {result['mean_return']:8.1f} "
                         f"± {result['std_return']:5.1f}{extra}")
        self.bar.update(step, ev=result["mean_return"])
        self.eval_seconds += time.perf_counter() - t0

    def check_health(self, step: int) -> None:
        """Raises TrainingDiverged if anything went non-finite (a host sync: call it only
        where the loop syncs anyway)."""
        try:
            check_health(self.state, step, self.last_saved)
        except TrainingDiverged:
            self.log.flush()
            raise

    def save(self, at_episode_start: bool) -> None:
        self.log.sync()  # the checkpoint vouches for these bytes
        counters = dataclasses.replace(self.c, train_seconds=self.c.train_seconds + self.elapsed())
        tree = {"state": self.state, "action": self.action, "obs": self.obs}
        snapshot = env_snapshot(self.env, self.reset_rng if at_episode_start else None)
        self.last_saved = save_payload(self.ckpt_dir, self.config, tree, counters, snapshot,
                                       self.log.position())

    def write_outputs(self, seconds: float, loop_eval_seconds: float) -> dict[str, Any]:
        """``eval.json``, ``rewards.png`` and ``timing.json``; returns the result of ``train``."""
        c = self.c
        steady = seconds - loop_eval_seconds - self.first_step_seconds
        steps = c.step - self.start_step
        timing = {
            "loop_seconds": seconds,
            "eval_seconds_in_loop": loop_eval_seconds,
            "first_step_seconds": self.first_step_seconds,
            "steps_per_second": (steps - 1) / steady if steps > 1 and steady > 0 else None,
            "loop_seconds_all_parts": c.train_seconds + seconds,
            "note": "steps_per_second: env steps/s of the loop after the first (compiling) step, "
                    "evaluations excluded; of the last part only when the run was resumed",
        }
        final = write_outputs(self.run_dir, c.evals[-1], c.evals, timing)
        return {**final, "steps_per_second": timing["steps_per_second"], "run_dir": str(self.run_dir)}
