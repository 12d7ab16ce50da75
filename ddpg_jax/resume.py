"""The resume payload: what a checkpoint of a training run holds, and reading it back.

A checkpoint of a run is the pytree ``{"state", "action", "obs"}`` (the device state, the
next action, and the observation that action is for) with, in its JSON header, the
loop's counters and evaluation history, the environment's RNG state and position in its
episode, and the length and hash of the metrics files. Everything is checked before any
file is touched: a checkpoint that is damaged, was written with another config, or does
not agree with itself (its name, its counters, a replayed reset) fails with one
``CheckpointError`` line naming the file.

``load_run`` reads a run's config and checkpointed state for evaluation.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.checkpoint import (
    CheckpointError,
    check_checkpoint_dir,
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
from ddpg_jax.envs import EnvSpec, env_snapshot, make_env, restore_env
from ddpg_jax.errors import NonFiniteParameters  # noqa: F401 (importable from here too)
from ddpg_jax.rundir import CHECKPOINT_DIR, FINAL_FILES
from ddpg_jax.runlog import rewind
from ddpg_jax.train_step import TrainState, TrainStep, train_step_for

# Fields a resumed run may change: they decide when to stop and what to keep on disk,
# never what the run computes.
RESUME_MUTABLE = ("total_steps", "checkpoint_every", "keep_checkpoints")
# The observation as the train step takes it (``pack`` casts to float32): the resumed
# run computes exactly what the first one did.
OBS_DTYPE = np.float32


def non_finite_parts(state: TrainState) -> list[str]:
    """The parts of ``state.agent`` (``actor_params``, ``critic_opt``, ...) that hold a
    non-finite value; read on the host (zero-copy on CPU, no compilation)."""
    return [name for name, part in state.agent._asdict().items()
            if not all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(part))]


@dataclasses.dataclass
class Counters:
    """What the host loop carries between steps, besides the device state."""

    step: int = 0
    episode: int = 0
    ep_return: float = 0.0
    ep_len: int = 0
    evals: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    train_seconds: float = 0.0


@dataclasses.dataclass
class ResumePoint:
    """A checked checkpoint to continue from."""

    path: Path
    state: TrainState
    action: jax.Array  # [act_dim], the next action
    obs: np.ndarray  # [obs_dim], the observation it is for
    counters: Counters
    log_position: dict[str, Any]  # RunLog.position() when it was written


def template(ts: TrainStep, spec: EnvSpec) -> dict[str, Any]:
    """The checkpointed pytree's shapes: the device state, the next action, its observation."""
    return {
        "state": jax.eval_shape(ts.init, jax.random.PRNGKey(0)),
        "action": jax.ShapeDtypeStruct((spec.act_dim,), jnp.float32),
        "obs": jax.ShapeDtypeStruct((spec.obs_dim,), OBS_DTYPE),
    }


def save_point(
    ckpt_dir: Path, config: Config, state: TrainState, action: jax.Array, obs: np.ndarray,
    counters: Counters, env: gym.Env, reset_rng: dict[str, Any] | None,
    log_position: dict[str, Any],
) -> Path:
    """Writes the checkpoint of step ``counters.step`` and keeps the newest ``keep_checkpoints``.

    Args:
      ckpt_dir: the run's checkpoint directory.
      config: the run's config.
      state, action, obs: the device state, the next action and the observation it is for.
      counters: the loop's counters, ``train_seconds`` including the current part.
      env: the environment, positioned where ``obs`` came from.
      reset_rng: ``np_random``'s state before the reset that began this episode, where
        ``env`` cannot be captured mid-episode and the episode just began (else None).
      log_position: ``RunLog.position()`` after a ``sync``.
    """
    extra = {
        "env_steps": counters.step,
        "episodes": counters.episode,
        "loop": dataclasses.asdict(counters),
        "env": env_snapshot(env, reset_rng),
        "metrics": log_position,
    }
    tree = {"state": state, "action": action, "obs": np.asarray(obs, OBS_DTYPE)}
    path = save_checkpoint(checkpoint_path(ckpt_dir, counters.step), tree, config.to_dict(), extra)
    prune_checkpoints(ckpt_dir, config.keep_checkpoints)
    return path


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


def _counters_from(extra: dict[str, Any], path: Path) -> Counters:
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
    return Counters(ints["step"], ints["episode"], float(floats["ep_return"]), ints["ep_len"],
                    evals, float(floats["train_seconds"]))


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


def _check_payload(path: Path, step: int, tree: dict[str, Any], extra: dict[str, Any],
                   env: gym.Env, seed: int) -> Counters:
    """The header's counters, checked against the arrays and the environment, which it
    puts where the checkpoint left it."""
    counters = _counters_from(extra, path)
    if counters.step != step or int(tree["state"].env_steps) != step:
        raise corrupt(path, f"it holds step {counters.step}, not the step {step} of its name")
    try:
        replayed = restore_env(env, extra.get("env"), seed)
    except ValueError as e:
        raise CheckpointError(f"checkpoint {str(path)!r} cannot be resumed: {e}") from None
    if replayed is not None and not np.array_equal(np.asarray(replayed, OBS_DTYPE), tree["obs"]):
        raise CheckpointError(
            f"checkpoint {str(path)!r} cannot be resumed: replaying the environment's "
            "reset gave another observation"
        )
    if not isinstance(extra.get("metrics"), dict):
        raise corrupt(path, "it does not record the metrics files' lengths")
    return counters


def _load_resume_point(run_dir: Path, config: Config, ts: TrainStep, spec: EnvSpec,
                       env: gym.Env) -> ResumePoint:
    """Reads and checks the newest checkpoint and puts ``env`` where it was; changes no file."""
    step, path, header, older = _newest(run_dir)
    if isinstance(header.get("extra"), dict) and "ondevice" in header["extra"]:
        raise ValueError(
            f"run_dir={str(run_dir)!r} was trained on the device; allowed: ddpg-jax train "
            f"--on-device --resume {str(run_dir.parent)!r} (its batch's directory)")
    _same_run(header["config"], config, path)  # before the arrays: name the field, not a leaf
    try:
        tree, header = load_checkpoint(path, template(ts, spec))
        counters = _check_payload(path, step, tree, header["extra"], env, config.seed)
    except CheckpointError as e:
        raise CheckpointError(f"{e}{older}") from None
    if config.total_steps < step:
        raise ValueError(
            f"total_steps={config.total_steps} is invalid for --resume: the checkpoint "
            f"{str(path)!r} is at step {step}; allowed: total_steps >= {step}"
        )
    state = jax.device_put(tree["state"])
    return ResumePoint(path, state, jnp.asarray(tree["action"]), tree["obs"], counters,
                       header["extra"]["metrics"])


def resume_point(run_dir: Path, config: Config, ts: TrainStep, spec: EnvSpec,
                 env: gym.Env) -> ResumePoint:
    """Checks the newest checkpoint of ``run_dir``, then cuts the metrics files back to
    it and removes interrupted checkpoint writes; ``env`` is put where it was.

    Raises:
      ValueError: no run to resume, a bad or mismatched checkpoint (``CheckpointError``),
        metrics files that differ from what the checkpoint recorded, an entry named like a
        checkpoint that is not a file, or a finished run (all of ``FINAL_FILES`` written).
    """
    if not run_dir.is_dir():
        raise ValueError(f"run_dir={str(run_dir)!r} does not exist; nothing to resume")
    point = _load_resume_point(run_dir, config, ts, spec, env)
    check_checkpoint_dir(run_dir / CHECKPOINT_DIR)
    # A run that died after its last checkpoint (writing its outputs) is not finished:
    # resuming it repeats the final evaluation and writes the outputs.
    if point.counters.step == config.total_steps and all(
        (run_dir / name).is_file() for name in FINAL_FILES
    ):
        raise ValueError(
            f"run_dir={str(run_dir)!r} has finished its total_steps={config.total_steps}; "
            "allowed: --resume with a larger --total-steps"
        )
    # Every check passed: only now touch the files.
    rewind(run_dir, point.log_position, source=f"checkpoint {str(point.path)!r}")
    remove_temporaries(run_dir / CHECKPOINT_DIR)
    return point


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


def load_run(run_dir: str | Path, checkpoint: str | Path | None = None) -> tuple[Config, TrainStep, TrainState]:
    """Loads a run's config and checkpointed state (by default its newest checkpoint).

    Raises:
      ValueError: a missing or invalid ``config.json``, or a bad checkpoint; one with
        non-finite parameters is ``NonFiniteParameters``.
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
    env, spec = make_env(config.gym_id)
    env.close()
    ts = train_step_for(config, spec.obs_dim, spec.act_dim)
    tree, header = load_checkpoint(checkpoint, template(ts, spec))
    _same_run(header["config"], config, Path(checkpoint))
    bad = non_finite_parts(tree["state"])
    if bad:
        raise NonFiniteParameters(
            f"checkpoint {str(checkpoint)!r} holds non-finite values in {bad[0]}; "
            "allowed: a checkpoint with finite parameters (training never writes another)"
        )
    return config, ts, jax.device_put(tree["state"])
