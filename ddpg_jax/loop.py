"""The host loop: a real Gymnasium environment driven by the fused train step.

Numpy lives at the edge: each environment step costs one jitted call, which adds the
transition, learns, and returns the next action. The loop only scales actions to the
environment's bounds, steps and resets the environment, and writes metrics.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ddpg_jax.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from ddpg_jax.config import Config
from ddpg_jax.envs import make_env, scale_action
from ddpg_jax.evaluate import convergence_step, evaluate
from ddpg_jax.plotting import plot_runs
from ddpg_jax.runlog import RunLog
from ddpg_jax.train_step import TrainState, TrainStep, make_train_step

RUN_FILES = ("config.json", "metrics.jsonl", "episodes.csv", "eval.json", "checkpoint.npz",
             "rewards.png", "timing.json")


def default_run_dir(config: Config) -> Path:
    return Path("runs") / f"{config.env_id}-seed{config.seed}"


def prepare_run_dir(run_dir: str | Path, overwrite: bool) -> Path:
    """Creates ``run_dir``; refuses to touch an earlier run's files unless ``overwrite``."""
    run_dir = Path(run_dir)
    existing = [name for name in RUN_FILES if (run_dir / name).exists()]
    if existing and not overwrite:
        raise ValueError(
            f"run_dir={str(run_dir)!r} already holds a run ({existing[0]}); "
            "allowed: a new directory, or pass --overwrite"
        )
    for name in existing:
        p = run_dir / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


class _Progress:
    """A rich progress bar with the last episode return and env steps/s."""

    def __init__(self, total: int, enabled: bool):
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
        self.task = self.bar.add_task("train", total=total, rate=0.0, ret=float("nan"), ev=float("nan"))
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


def train(
    config: Config,
    run_dir: str | Path | None = None,
    *,
    overwrite: bool = False,
    progress: bool | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Trains DDPG on ``config.env_id`` and writes the run directory.

    Writes ``config.json``, ``metrics.jsonl`` (episode, loss and evaluation records),
    ``episodes.csv``, ``eval.json`` (the final evaluation), ``checkpoint.npz``,
    ``rewards.png`` and ``timing.json`` (wall-clock figures, kept apart so the other
    files are reproducible bit for bit).

    Args:
      config: the run's config.
      run_dir: where to write (default ``runs/{env_id}-seed{seed}``).
      overwrite: replace an earlier run's files in ``run_dir``.
      progress: show a progress bar (default: when stderr is a terminal).
      quiet: print nothing (not even the per-evaluation lines).

    Returns:
      The final evaluation (as in ``eval.json``) plus ``steps_per_second``.
    """
    env, spec = make_env(config.env_id)  # fails early on a bad id or action space
    run_dir = prepare_run_dir(run_dir or default_run_dir(config), overwrite)
    (run_dir / "config.json").write_text(json.dumps(config.to_dict(), indent=2) + "\n")
    if progress is None:
        progress = sys.stderr.isatty() and not quiet
    bar = _Progress(config.total_steps, progress)

    ts = make_train_step(config, spec.obs_dim, spec.act_dim)
    step_fn = jax.jit(ts.step, donate_argnums=0)
    first_action = jax.jit(ts.first_action, donate_argnums=0)
    act = jax.jit(ts.agent.act)
    state = ts.init(jax.random.PRNGKey(config.seed))

    def policy(obs):
        return act(state.agent.actor_params, obs)

    evals: list[dict[str, Any]] = []

    eval_seconds = 0.0

    def run_eval(step: int) -> dict[str, Any]:
        nonlocal eval_seconds
        t0 = time.perf_counter()
        result = evaluate(policy, config.env_id, config.eval_episodes, config.eval_seed)
        log.write("eval", step=step, **{k: v for k, v in result.items() if k != "returns"})
        evals.append({"step": step, **result})
        if not quiet:
            extra = f", upright {result['upright_share']:.2f}" if "upright_share" in result else ""
            bar.log(f"step {step:>7d}  eval return {result['mean_return']:8.1f} "
                    f"± {result['std_return']:5.1f}{extra}")
        bar.update(step, ev=result["mean_return"])
        eval_seconds += time.perf_counter() - t0
        return result

    low, high = spec.action_low, spec.action_high
    with RunLog(run_dir) as log:
        obs, _ = env.reset(seed=config.seed)
        env.action_space.seed(config.seed)
        if config.eval_every:
            run_eval(0)
        state, action = first_action(state, obs)
        episode, ep_return, ep_len = 0, 0.0, 0
        t_start = time.perf_counter()
        losses = None
        for t in range(1, config.total_steps + 1):
            a = np.asarray(action)
            next_obs, reward, terminated, truncated, _ = env.step(scale_action(a, low, high))
            ep_return += float(reward)
            ep_len += 1
            if terminated or truncated:
                policy_obs, _ = env.reset()
            else:
                policy_obs = next_obs
            packed = ts.pack(obs, a, reward, next_obs, terminated, truncated, policy_obs)
            state, action, losses = step_fn(state, packed)
            if t == 1:  # the first call compiles; keep it out of the steady-state rate
                np.asarray(action)
                first_step_seconds = time.perf_counter() - t_start
            obs = policy_obs
            if terminated or truncated:
                episode += 1
                log.write("episode", episode=episode, step=t, **{"return": ep_return}, length=ep_len)
                bar.update(t, ret=ep_return, rate=t / (time.perf_counter() - t_start))
                ep_return, ep_len = 0.0, 0
            if t % config.log_every == 0:
                log.write("train", step=t, updates=int(state.agent.step),
                          **{k: float(v) for k, v in losses._asdict().items()})
            if config.eval_every and t % config.eval_every == 0:
                run_eval(t)
                log.flush()
        np.asarray(action)
        seconds = time.perf_counter() - t_start
        loop_eval_seconds = eval_seconds
        if not evals or evals[-1]["step"] != config.total_steps:
            run_eval(config.total_steps)
    bar.stop()
    env.close()

    final = dict(evals[-1])
    final["convergence_step"] = convergence_step(
        [e["step"] for e in evals], [e["mean_return"] for e in evals]
    )
    final["best_mean_return"] = max(e["mean_return"] for e in evals)
    (run_dir / "eval.json").write_text(json.dumps(final, indent=2) + "\n")
    save_checkpoint(run_dir / "checkpoint.npz", state, config.to_dict(),
                    {"env_steps": config.total_steps, "episodes": episode})
    plot_runs([run_dir], run_dir / "rewards.png")
    steady = seconds - loop_eval_seconds - first_step_seconds
    timing = {
        "loop_seconds": seconds,
        "eval_seconds_in_loop": loop_eval_seconds,
        "first_step_seconds": first_step_seconds,
        "steps_per_second": (config.total_steps - 1) / steady if steady > 0 else None,
        "note": "steps_per_second: env steps/s of the loop after the first (compiling) step, "
                "evaluations excluded",
    }
    (run_dir / "timing.json").write_text(json.dumps(timing, indent=2) + "\n")
    return {**final, "steps_per_second": timing["steps_per_second"], "run_dir": str(run_dir)}


def load_run(run_dir: str | Path) -> tuple[Config, TrainStep, TrainState]:
    """Loads a finished run's config and checkpointed state.

    Raises:
      ValueError: a missing or invalid ``config.json``, or a bad checkpoint.
    """
    run_dir = Path(run_dir)
    config_path = run_dir / "config.json"
    if not config_path.exists():
        raise ValueError(f"run_dir={str(run_dir)!r} holds no config.json; not a ddpg_jax run directory")
    try:
        values = json.loads(config_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{str(config_path)!r} is not valid JSON: {e}") from None
    config = Config.from_dict(values, source=str(config_path))
    env, spec = make_env(config.env_id)
    env.close()
    ts = make_train_step(config, spec.obs_dim, spec.act_dim)
    template = jax.eval_shape(ts.init, jax.random.PRNGKey(0))
    state, header = load_checkpoint(run_dir / "checkpoint.npz", template)
    if header.get("config") != config.to_dict():
        raise CheckpointError(
            f"checkpoint {str(run_dir / 'checkpoint.npz')!r} was written with another config "
            f"than {str(config_path)!r}"
        )
    return config, ts, state
