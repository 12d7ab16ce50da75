"""The host loop: a real Gymnasium environment driven by the fused train step.

Numpy lives at the edge: each environment step costs one jitted call, which adds the
transition, learns, and returns the next action. The loop only scales actions to the
environment's bounds, steps and resets the environment, writes metrics, and keeps the
run recoverable:

- every ``checkpoint_every`` steps, at the end, and on SIGINT/SIGTERM it writes a
  checkpoint (atomically) of everything that determines the rest of the run: the device
  state, the next action, the environment's RNG state and position in its episode, the
  loop's counters and evaluation history, and the length and hash of the metrics files;
- ``train(..., resume=True)`` continues from the newest checkpoint, cutting the metrics
  files back to what it covers, so that a stopped and resumed run writes the same files
  and parameters, bit for bit, as one that never stopped;
- the device state records the first step at which a loss or the action went
  non-finite; the loop reads it (with a check of the parameters) where it syncs anyway,
  at logging, evaluation and checkpoint points, and stops before a bad state is saved.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.checkpoint import (
    CheckpointError,
    checkpoint_path,
    corrupt,
    list_checkpoints,
    load_checkpoint,
    prune_checkpoints,
    read_header,
    remove_temporaries,
    save_checkpoint,
)
from ddpg_jax.config import Config
from ddpg_jax.envs import (
    EnvSpec,
    can_snapshot_mid_episode,
    env_snapshot,
    make_env,
    restore_env,
    step_env,
)
from ddpg_jax.evaluate import convergence_step, evaluate
from ddpg_jax.plotting import plot_runs
from ddpg_jax.runlog import RunLog, rewind
from ddpg_jax.tracking import TENSORBOARD_DIR, check_track, make_tracker
from ddpg_jax.train_step import HEALTH_FIELDS, TrainState, TrainStep, make_train_step

RUN_FILES = ("config.json", "metrics.jsonl", "episodes.csv", "eval.json", "checkpoints",
             "checkpoint.npz", "rewards.png", "timing.json", TENSORBOARD_DIR)
CHECKPOINT_DIR = "checkpoints"
# Fields a resumed run may change: they decide when to stop and what to keep on disk,
# never what the run computes.
RESUME_MUTABLE = ("total_steps", "checkpoint_every", "keep_checkpoints")


class TrainingInterrupted(Exception):
    """SIGINT or SIGTERM stopped training; a checkpoint of the last finished step was written."""

    def __init__(self, signum: int, step: int, checkpoint: Path | None, run_dir: Path):
        self.signum, self.step, self.checkpoint, self.run_dir = signum, step, checkpoint, run_dir
        self.exit_code = 128 + signum  # the shell's convention: 130 for SIGINT, 143 for SIGTERM
        where = f"wrote {checkpoint}" if checkpoint else "no checkpoint written"
        super().__init__(f"{signal.Signals(signum).name} at step {step}; {where}")


class TrainingDiverged(RuntimeError):
    """A loss, the action or a parameter became non-finite; nothing after it was saved."""


def default_run_dir(config: Config) -> Path:
    return Path("runs") / f"{config.env_id}-seed{config.seed}"


def prepare_run_dir(run_dir: str | Path, overwrite: bool) -> Path:
    """Creates ``run_dir``; refuses to touch an earlier run's files unless ``overwrite``."""
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise ValueError(f"run_dir={str(run_dir)!r} is a file; allowed: a directory")
    existing = [name for name in RUN_FILES if (run_dir / name).exists()]
    if existing and not overwrite:
        raise ValueError(
            f"run_dir={str(run_dir)!r} already holds a run ({existing[0]}); "
            "allowed: a new directory, --resume to continue it, or --overwrite"
        )
    for name in existing:
        p = run_dir / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


def _available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux's MemAvailable, else physical)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def check_resources(config: Config, spec: EnvSpec) -> None:
    """Refuses sizes that cannot fit in this machine's memory, naming the field to shrink.

    A rough upper estimate: the buffer, eight float32 copies of the parameters (online,
    target, two Adam moments, gradients, updates, ...) and a dozen batch-sized
    activations per hidden unit.
    """
    o, a = spec.obs_dim, spec.act_dim
    hidden = config.hidden_sizes

    def mlp(n_in: int, n_out: int) -> int:
        sizes = (n_in, *hidden, n_out)
        return sum(i * j + j for i, j in zip(sizes[:-1], sizes[1:], strict=True))

    parts = {
        # Per slot: obs, action, reward, next_obs, terminated, episode_end, and for
        # prioritized replay about 8/7 sum-tree nodes (rounded up to 2).
        "buffer_size": 4 * config.buffer_size * (2 * o + a + 3 + 2 * (config.buffer == "prioritized")),
        "hidden_sizes": 4 * 8 * (mlp(o, a) + mlp(o + a, 1)),
        "batch_size": 4 * 12 * config.batch_size * (sum(hidden) + o + a),
    }
    available = _available_memory()
    if available is None:
        return
    total = sum(parts.values())
    if total > 0.8 * available:
        field = max(parts, key=parts.get)
        value = getattr(config, field)
        shown = list(value) if isinstance(value, tuple) else value
        raise ValueError(
            f"{field}={str(shown)[:60]} is invalid: the run would need about {total / 2**30:.1f} "
            f"GiB of memory (obs_dim {o}, act_dim {a}), {available / 2**30:.1f} GiB are available; "
            "allowed: a smaller buffer_size, hidden_sizes or batch_size"
        )


class _Progress:
    """A rich progress bar with the last episode return and env steps/s."""

    def __init__(self, total: int, enabled: bool, start: int = 0):
        self.enabled = enabled
        if not enabled:
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("[bold]train"), BarColumn(), MofNCompleteColumn(),
            TextColumn("{task.fields[rate]:>6.0f} steps/s"),
            TextColumn("return {task.fields[ret]:>8.1f}"),
            TextColumn("eval {task.fields[ev]:>8.1f}"),
            TimeElapsedColumn(), TimeRemainingColumn(),
            transient=False, console=None,
        )
        self.task = self.bar.add_task("train", total=total, completed=start, rate=0.0,
                                      ret=float("nan"), ev=float("nan"))
        self.bar.start()

    def update(self, step: int, **fields: float) -> None:
        if self.enabled:
            self.bar.update(self.task, completed=step, **fields)

    def log(self, message: str) -> None:
        if self.enabled:
            self.bar.console.log(message)
        else:
            print(message, file=sys.stderr, flush=True)

    def stop(self) -> None:
        if self.enabled:
            self.bar.stop()


class _StopSignals:
    """SIGINT/SIGTERM ask the loop to stop after the current step; a second one stops now.

    The handlers are installed only in the main thread (Python's rule), never over an
    ignored signal (``nohup``, or a shell's background job), and the previous ones are
    restored on exit."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self.previous: dict[int, Any] = {}

    def __enter__(self) -> _StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                if signal.getsignal(s) is not signal.SIG_IGN:
                    self.previous[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            # Second signal: stop at once. Checkpoints are written to a temporary file
            # and renamed, so whatever is cut short here cannot corrupt them.
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            raise SystemExit(128 + signum)
        self.signum = signum

    def __exit__(self, *exc: Any) -> None:
        for s, handler in self.previous.items():
            signal.signal(s, handler)


@dataclasses.dataclass
class _Counters:
    """What the host loop carries between steps, besides the device state."""

    step: int = 0
    episode: int = 0
    ep_return: float = 0.0
    ep_len: int = 0
    evals: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    train_seconds: float = 0.0


@dataclasses.dataclass
class _ResumePoint:
    path: Path
    state: TrainState
    action: jax.Array
    obs: np.ndarray
    counters: _Counters
    log_position: dict[str, Any]


def _template(ts: TrainStep, spec: EnvSpec) -> dict[str, Any]:
    """The checkpointed pytree's shapes: the device state and the next action."""
    return {
        "state": jax.eval_shape(ts.init, jax.random.PRNGKey(0)),
        "action": jax.ShapeDtypeStruct((spec.act_dim,), jnp.float32),
    }


def _same_run(saved: dict[str, Any], config: Config, path: Path) -> None:
    """Raises unless the checkpoint's config is ``config`` up to ``RESUME_MUTABLE``."""
    try:
        saved_config = Config.from_dict(saved, source="its config")
    except ValueError as e:
        raise corrupt(path, e) from None
    mine, theirs = config.to_dict(), saved_config.to_dict()
    for name in mine:
        if name not in RESUME_MUTABLE and mine[name] != theirs[name]:
            raise CheckpointError(
                f"checkpoint {str(path)!r} was written with another config: "
                f"{name}={theirs[name]!r}, this run has {name}={mine[name]!r}"
            )


def _array_json(a: np.ndarray) -> dict[str, Any]:
    return {"dtype": a.dtype.str, "shape": list(a.shape), "values": a.ravel().tolist()}


def _array_from_json(raw: Any, path: Path, what: str) -> np.ndarray:
    try:
        if not isinstance(raw, dict) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw["values"]
        ):
            raise ValueError("not a table of numbers")
        dtype = np.dtype(raw["dtype"])
        if dtype.kind not in "fiu":
            raise ValueError(f"dtype {dtype} is not numeric")
        return np.asarray(raw["values"], dtype).reshape([int(n) for n in raw["shape"]])
    except Exception as e:
        raise corrupt(path, f"{what}: {e}") from None


def _counters_from(extra: dict[str, Any], path: Path) -> _Counters:
    loop = extra.get("loop")

    def bad(reason: str) -> CheckpointError:
        return corrupt(path, f"loop state: {reason}")

    if not isinstance(loop, dict):
        raise bad("missing")
    ints = {k: loop.get(k) for k in ("step", "episode", "ep_len")}
    if not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in ints.values()):
        raise bad(f"counters {ints} are not non-negative integers")
    floats = {k: loop.get(k) for k in ("ep_return", "train_seconds")}
    if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in floats.values()):
        raise bad(f"{floats} are not numbers")
    evals = loop.get("evals")
    if not isinstance(evals, list) or not all(
        isinstance(e, dict) and isinstance(e.get("step"), int)
        and isinstance(e.get("mean_return"), (int, float)) for e in evals
    ):
        raise bad("evaluation history is not a list of evaluations")
    return _Counters(ints["step"], ints["episode"], float(floats["ep_return"]), ints["ep_len"],
                     evals, float(floats["train_seconds"]))


def _load_resume_point(run_dir: Path, config: Config, ts: TrainStep, spec: EnvSpec, env) -> _ResumePoint:
    """Reads and checks the newest checkpoint and puts ``env`` where it was; changes no file."""
    step, path, header, older = _newest(run_dir)
    _same_run(header["config"], config, path)  # before the arrays: name the field, not a leaf
    try:
        tree, header = load_checkpoint(path, _template(ts, spec))
        extra = header["extra"]
        counters = _counters_from(extra, path)
        if counters.step != step or int(tree["state"].env_steps) != step:
            raise corrupt(path, f"it holds step {counters.step}, not the step {step} of its name")
        obs = _array_from_json(extra.get("loop", {}).get("obs"), path, "observation")
        if obs.shape != (spec.obs_dim,):
            raise corrupt(path, f"observation has shape {list(obs.shape)}, expected [{spec.obs_dim}]")
        try:
            replayed = restore_env(env, extra.get("env"), config.seed)
        except ValueError as e:
            raise CheckpointError(f"checkpoint {str(path)!r} cannot be resumed: {e}") from None
        if replayed is not None and not np.array_equal(replayed, obs):
            raise CheckpointError(
                f"checkpoint {str(path)!r} cannot be resumed: replaying the environment's "
                "reset gave another observation"
            )
        if not isinstance(extra.get("metrics"), dict):
            raise corrupt(path, "it does not record the metrics files' lengths")
    except CheckpointError as e:
        raise CheckpointError(f"{e}{older}") from None
    if config.total_steps < step:
        raise ValueError(
            f"total_steps={config.total_steps} is invalid for --resume: the checkpoint "
            f"{str(path)!r} is at step {step}; allowed: total_steps >= {step}"
        )
    state = jax.device_put(tree["state"])
    return _ResumePoint(path, state, jnp.asarray(tree["action"]), obs, counters, extra["metrics"])


def _newest(run_dir: Path) -> tuple[int, Path, dict[str, Any], str]:
    """The newest checkpoint: ``(step, path, header, hint)``; ``hint`` names the older
    checkpoint to fall back on, for error messages."""
    found = list_checkpoints(run_dir / CHECKPOINT_DIR)
    if not found:
        raise ValueError(
            f"run_dir={str(run_dir)!r} holds no checkpoint to resume from "
            f"({CHECKPOINT_DIR}/step-*.npz); allowed: a run directory written by `ddpg-jax train`"
        )
    step, path = found[-1]
    hint = f"; delete it to resume from {found[-2][1].name}" if len(found) > 1 else ""
    try:
        header = read_header(path)
    except CheckpointError as e:
        raise CheckpointError(f"{e}{hint}") from None
    return step, path, header, hint


def resume_config(run_dir: str | Path) -> Config:
    """The config of the newest checkpoint in ``run_dir`` (what ``--resume`` starts from).

    Raises:
      ValueError: no run there, or a checkpoint that cannot be read.
    """
    _, path, header, _ = _newest(Path(run_dir))
    try:
        return Config.from_dict(header["config"], source="its config")
    except ValueError as e:
        raise corrupt(path, e) from None


def train(
    config: Config,
    run_dir: str | Path | None = None,
    *,
    overwrite: bool = False,
    resume: bool = False,
    progress: bool | None = None,
    quiet: bool = False,
    track: str | None = None,
) -> dict[str, Any]:
    """Trains DDPG on ``config.env_id`` and writes the run directory.

    Writes ``config.json``, ``metrics.jsonl`` (episode, loss and evaluation records),
    ``episodes.csv``, ``checkpoints/step-*.npz`` (the newest ``keep_checkpoints``),
    ``eval.json`` (the final evaluation), ``rewards.png`` and ``timing.json`` (wall-clock
    figures, kept apart so the other files are reproducible bit for bit).

    Args:
      config: the run's config.
      run_dir: where to write (default ``runs/{env_id}-seed{seed}``).
      overwrite: replace an earlier run's files in ``run_dir``.
      resume: continue the run in ``run_dir`` from its newest checkpoint; ``config`` may
        differ from the run's only in ``RESUME_MUTABLE`` (e.g. a larger ``total_steps``).
      progress: show a progress bar (default: when stderr is a terminal).
      quiet: print nothing (not even the per-evaluation lines).
      track: also mirror the records to a tracker (``"tensorboard"``: event files in
        ``run_dir/tensorboard``); the metrics files are the same either way.

    Returns:
      The final evaluation (as in ``eval.json``) plus ``steps_per_second``.

    Raises:
      ValueError: a bad config, run directory or checkpoint (``CheckpointError``).
      TrainingInterrupted: SIGINT/SIGTERM; the checkpoint was written first.
      TrainingDiverged: a non-finite loss, action or parameter; the newest checkpoint is
        the last good one.
    """
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other; allowed: one of them")
    check_track(track)
    env, spec = make_env(config.env_id)  # fails early on a bad id or action space
    try:
        return _train(config, run_dir, env, spec, overwrite, resume, progress, quiet, track)
    finally:
        env.close()


def _train(config, run_dir, env, spec, overwrite, resume, progress, quiet, track) -> dict[str, Any]:
    check_resources(config, spec)
    run_dir = Path(run_dir or default_run_dir(config))
    ckpt_dir = run_dir / CHECKPOINT_DIR
    ts = make_train_step(config, spec.obs_dim, spec.act_dim)

    if resume:
        if not run_dir.is_dir():
            raise ValueError(f"run_dir={str(run_dir)!r} does not exist; nothing to resume")
        point = _load_resume_point(run_dir, config, ts, spec, env)
        if point.counters.step == config.total_steps and (run_dir / "eval.json").exists():
            raise ValueError(
                f"run_dir={str(run_dir)!r} has finished its total_steps={config.total_steps}; "
                "allowed: --resume with a larger --total-steps"
            )
        # Every check passed: only now touch the files.
        rewind(run_dir, point.log_position, source=f"checkpoint {str(point.path)!r}")
        remove_temporaries(ckpt_dir)
        state, action, obs, c = point.state, point.action, point.obs, point.counters
        last_saved: Path | None = point.path
    else:
        run_dir = prepare_run_dir(run_dir, overwrite)
        # One compile instead of hundreds of eager ops (and one cache entry).
        state, action, obs, c = jax.jit(ts.init)(jax.random.PRNGKey(config.seed)), None, None, _Counters()
        last_saved = None
    (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")

    if progress is None:
        progress = sys.stderr.isatty() and not quiet
    bar = _Progress(config.total_steps, progress, c.step)
    step_fn = jax.jit(ts.step, donate_argnums=0)
    first_action = jax.jit(ts.first_action, donate_argnums=0)
    act = jax.jit(ts.agent.act)

    def policy(o):
        return act(state.agent.actor_params, o)

    eval_seconds = 0.0

    def run_eval(step: int) -> dict[str, Any]:
        nonlocal eval_seconds
        t0 = time.perf_counter()
        result = evaluate(policy, config.env_id, config.eval_episodes, config.eval_seed)
        log.write("eval", step=step, **{k: v for k, v in result.items() if k != "returns"})
        c.evals.append({"step": step, **result})
        if not quiet:
            share = result.get("pendulum_upright_share")
            extra = "" if share is None else f", upright {share:.2f}"
            bar.log(f"step {step:>7d}  eval return {result['mean_return']:8.1f} "
                    f"± {result['std_return']:5.1f}{extra}")
        bar.update(step, ev=result["mean_return"])
        eval_seconds += time.perf_counter() - t0
        return result

    def check_health(step: int) -> None:
        """Raises TrainingDiverged if anything went non-finite (a host sync: call it only
        where the loop syncs anyway)."""
        first = {k: int(v) for k, v in zip(HEALTH_FIELDS, np.asarray(state.health), strict=True) if v}
        if first:
            name = min(first, key=first.get)
            where, what = first[name], f"{name} is non-finite"
        else:
            # On the host (zero-copy on CPU): no extra compilation, and cheap at this rate.
            bad = [name for name, part in state.agent._asdict().items()
                   if not all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(part))]
            if not bad:
                return
            where, what = step, f"{bad[0]} hold non-finite values (found at the check)"
        log.flush()
        kept = (f"the last good checkpoint is {last_saved}" if last_saved
                else "no checkpoint was written")
        raise TrainingDiverged(
            f"step {where}: {what}; training stopped, {kept} "
            "(a smaller actor_lr / critic_lr usually helps)"
        )

    reset_rng: dict[str, Any] | None = None  # np_random before the last reset (see env_snapshot)

    def save(at_episode_start: bool) -> Path:
        log.sync()  # the checkpoint vouches for these bytes
        extra = {
            "env_steps": c.step,
            "episodes": c.episode,
            "loop": {**dataclasses.asdict(c), "train_seconds": c.train_seconds + elapsed(),
                     "obs": _array_json(np.asarray(obs))},
            "env": env_snapshot(env, reset_rng if at_episode_start else None),
            "metrics": log.position(),
        }
        path = save_checkpoint(checkpoint_path(ckpt_dir, c.step), {"state": state, "action": action},
                               config.to_dict(), extra)
        prune_checkpoints(ckpt_dir, config.keep_checkpoints)
        return path

    t_start = time.perf_counter()

    def elapsed() -> float:
        return time.perf_counter() - t_start

    start_step = c.step
    first_step_seconds = 0.0
    with RunLog(run_dir, make_tracker(track, run_dir)) as log, _StopSignals() as signals, contextlib.ExitStack() as stack:
        stack.callback(bar.stop)
        if resume and not quiet:  # (once the signal handlers are in place)
            bar.log(f"resuming {run_dir} from {last_saved.name} (step {c.step})")
        if action is None:  # a new run
            obs, _ = env.reset(seed=config.seed)
            env.action_space.seed(config.seed)
            if config.eval_every:
                run_eval(0)
            state, action = first_action(state, obs)
            t_start = time.perf_counter()
        capturable = can_snapshot_mid_episode(env)  # after a reset: before it, state is None
        pending = False  # a checkpoint is due; without a capturable state it waits for a reset
        told = False
        while c.step < config.total_steps:
            c.step += 1
            t = c.step
            a = np.asarray(action)
            out = step_env(env, spec, a)
            c.ep_return += out.reward
            c.ep_len += 1
            done = out.done
            if done and not capturable:
                reset_rng = out.reset_rng
            policy_obs = out.policy_obs
            packed = ts.pack(obs, a, out.reward, out.next_obs, out.terminated, out.truncated,
                             policy_obs)
            state, action, losses = step_fn(state, packed)
            if t == start_step + 1:  # the first call compiles; keep it out of the steady-state rate
                np.asarray(action)
                first_step_seconds = elapsed()
            obs = policy_obs
            if done:
                c.episode += 1
                log.write("episode", episode=c.episode, step=t, **{"return": c.ep_return},
                          length=c.ep_len)
                bar.update(t, ret=c.ep_return, rate=(t - start_step) / max(elapsed(), 1e-9))
                c.ep_return, c.ep_len = 0.0, 0
            if t % config.log_every == 0:
                log.write("train", step=t, updates=int(state.agent.step),
                          **{k: float(v) for k, v in losses._asdict().items()})
                check_health(t)
            if config.eval_every and t % config.eval_every == 0:
                check_health(t)
                run_eval(t)
                log.flush()
            if (config.checkpoint_every and t % config.checkpoint_every == 0) or signals.signum:
                pending = True
            if pending and (capturable or done):
                check_health(t)
                last_saved = save(at_episode_start=done)
                pending = False
                if signals.signum:
                    raise TrainingInterrupted(signals.signum, t, last_saved, run_dir)
            elif signals.signum and not told:
                told = True
                bar.log("stopping at the end of this episode (this environment's state "
                        "cannot be saved mid-episode); a second signal stops at once")
        np.asarray(action)
        seconds = elapsed()
        loop_eval_seconds = eval_seconds
        check_health(c.step)
        if last_saved is None or last_saved != checkpoint_path(ckpt_dir, c.step):
            # Before the final evaluation: a later --resume to more steps drops it, as a
            # run that never stopped would not have made it.
            last_saved = save(at_episode_start=c.ep_len == 0)
        if not c.evals or c.evals[-1]["step"] != config.total_steps:
            run_eval(config.total_steps)
        if signals.signum:
            raise TrainingInterrupted(signals.signum, c.step, last_saved, run_dir)

    final = dict(c.evals[-1])
    final["convergence_step"] = convergence_step(
        [e["step"] for e in c.evals], [e["mean_return"] for e in c.evals]
    )
    final["best_mean_return"] = max(e["mean_return"] for e in c.evals)
    (run_dir / "eval.json").write_text(json.dumps(final, indent=2) + "\n")
    plot_runs([run_dir], run_dir / "rewards.png")
    steady = seconds - loop_eval_seconds - first_step_seconds
    steps = c.step - start_step
    timing = {
        "loop_seconds": seconds,
        "eval_seconds_in_loop": loop_eval_seconds,
        "first_step_seconds": first_step_seconds,
        "steps_per_second": (steps - 1) / steady if steps > 1 and steady > 0 else None,
        "loop_seconds_all_parts": c.train_seconds + seconds,
        "note": "steps_per_second: env steps/s of the loop after the first (compiling) step, "
                "evaluations excluded; of the last part only when the run was resumed",
    }
    (run_dir / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    return {**final, "steps_per_second": timing["steps_per_second"], "run_dir": str(run_dir)}


def load_run(run_dir: str | Path, checkpoint: str | Path | None = None) -> tuple[Config, TrainStep, TrainState]:
    """Loads a run's config and checkpointed state (by default its newest checkpoint).

    Raises:
      ValueError: a missing or invalid ``config.json``, or a bad checkpoint.
    """
    run_dir = Path(run_dir)
    config_path = run_dir / "config.json"
    if not config_path.exists():
        raise ValueError(f"run_dir={str(run_dir)!r} holds no config.json; not a ddpg_jax run directory")
    try:
        values = json.loads(config_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{str(config_path)!r} is not valid JSON: {e}") from None
    config = Config.from_dict(values, source=str(config_path))
    if checkpoint is None:
        found = list_checkpoints(run_dir / CHECKPOINT_DIR)
        if not found:
            raise ValueError(f"run_dir={str(run_dir)!r} holds no checkpoint ({CHECKPOINT_DIR}/step-*.npz)")
        checkpoint = found[-1][1]
    env, spec = make_env(config.env_id)
    env.close()
    ts = make_train_step(config, spec.obs_dim, spec.act_dim)
    tree, header = load_checkpoint(checkpoint, _template(ts, spec))
    _same_run(header["config"], config, Path(checkpoint))
    return config, ts, jax.device_put(tree["state"])
