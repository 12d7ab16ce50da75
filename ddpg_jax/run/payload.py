"""The one checkpoint payload of a training run, for every loop.

A checkpoint of a run is the pytree ``{"state", "action", "obs"}`` (the train state, the
next action, and the observation that action is for) with, in its JSON header, the loop's
counters and evaluation history (``Counters``), the environment's part and the length and
hash of the metrics files. The environment's part is one of two kinds:

- ``"gymnasium"``: a Gymnasium environment's RNG state and position in its episode
  (``envs.env_snapshot``), in the header;
- ``"jax"``: a JAX environment's state pytree and its key, as arrays under ``"env"``
  (``{"state", "key"}``) beside the others.

Reading one back checks its counters against its name and arrays before any file is
touched; a damaged one fails with one ``CheckpointError`` line naming the file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.checkpoint import (
    CheckpointError,
    checkpoint_path,
    corrupt,
    load_checkpoint,
    prune_checkpoints,
    save_checkpoint,
)
from ddpg_jax.config import Config
from ddpg_jax.train_step import TrainStep

# The observation as the train step takes it (``pack`` casts to float32): the resumed
# run computes exactly what the first one did.
OBS_DTYPE = np.float32
GYMNASIUM, JAX = "gymnasium", "jax"
ENV_KINDS = (GYMNASIUM, JAX)


@dataclasses.dataclass
class Counters:
    """What a loop carries between steps for one run, besides the device state."""

    step: int = 0
    episode: int = 0
    ep_return: float = 0.0
    ep_len: int = 0
    evals: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    train_seconds: float = 0.0


def template(ts: TrainStep, obs_dim: int, act_dim: int, env: Any = None) -> dict[str, Any]:
    """The checkpointed pytree's shapes: the train state, the next action, its observation,
    and (``env``: the JAX environment's ``{"state", "key"}`` shapes) the environment."""
    tree = {
        "state": jax.eval_shape(ts.init, jax.random.PRNGKey(0)),
        "action": jax.ShapeDtypeStruct((act_dim,), jnp.float32),
        "obs": jax.ShapeDtypeStruct((obs_dim,), OBS_DTYPE),
    }
    if env is not None:
        tree["env"] = env
    return tree


def env_kind(header: dict[str, Any]) -> str:
    """The kind of a checkpoint's environment part (``ENV_KINDS``)."""
    extra = header.get("extra")
    kind = extra.get("env_kind", GYMNASIUM) if isinstance(extra, dict) else GYMNASIUM
    return kind if kind in ENV_KINDS else str(kind)


def save_payload(ckpt_dir: Path, config: Config, tree: dict[str, Any], counters: Counters,
                 env: dict[str, Any] | None, log_position: dict[str, Any]) -> Path:
    """Writes the checkpoint of step ``counters.step`` and keeps the newest ``keep_checkpoints``.

    Args:
      ckpt_dir: the run's checkpoint directory.
      config: the run's config.
      tree: ``{"state", "action", "obs"}`` and, for a JAX environment, ``"env"``.
      counters: the loop's counters, ``train_seconds`` including the current part.
      env: a Gymnasium environment's snapshot (``envs.env_snapshot``); None where the
        environment is in ``tree["env"]``.
      log_position: ``RunLog.position()`` after a ``sync``.
    """
    extra = {
        "env_steps": counters.step,
        "episodes": counters.episode,
        "loop": dataclasses.asdict(counters),
        "env_kind": GYMNASIUM if env is not None else JAX,
        "env": env if env is not None else {},
        "metrics": log_position,
    }
    tree = {**tree, "obs": np.asarray(tree["obs"], OBS_DTYPE)}
    path = save_checkpoint(checkpoint_path(ckpt_dir, counters.step), tree, config.to_dict(), extra)
    prune_checkpoints(ckpt_dir, config.keep_checkpoints)
    return path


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


def load_payload(path: Path, step: int, tmpl: dict[str, Any],
                 kind: str) -> tuple[dict[str, Any], Counters, dict[str, Any]]:
    """Reads and checks the checkpoint ``path`` of step ``step``: ``(tree, counters, extra)``.

    Raises:
      CheckpointError: a damaged checkpoint, one of another environment kind, or one
        whose counters do not agree with its name or its arrays.
    """
    tree, header = load_checkpoint(path, tmpl)
    extra = header["extra"]
    if env_kind(header) != kind:
        raise CheckpointError(f"checkpoint {str(path)!r} holds a {env_kind(header)} "
                              f"environment's state; allowed: a {kind} environment's")
    counters = _counters_from(extra, path)
    if counters.step != step or int(tree["state"].env_steps) != step:
        raise corrupt(path, f"it holds step {counters.step}, not the step {step} of its name")
    if not isinstance(extra.get("metrics"), dict):
        raise corrupt(path, "it does not record the metrics files' lengths")
    return tree, counters, extra
