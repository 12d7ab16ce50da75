"""Demonstration files: a policy's transitions, written by ``ddpg-jax evaluate RUN
--save-transitions FILE`` and read by ``ddpg-jax train --demos FILE``.

One ``.npz`` (numpy only, no pickles) holds, per transition ``i`` in episode order:
``obs [N, obs_dim]``, ``action [N, act_dim]`` (the actor's action in [-1, 1], as the
replay buffer stores it, before the environment's scaling), ``reward [N]``,
``next_obs [N, obs_dim]``, ``terminated [N]`` and ``truncated [N]`` (0 or 1), and a
header: ``env_id``, ``obs_dim``, ``act_dim``, ``episodes`` and ``format``.

``read_demos`` checks a file against the environment it is to train on and returns the
arrays; every failure is a ``ValueError`` of one line that names the file.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.atomic import atomic_open

FORMAT = "ddpg_jax-demos-1"
FIELDS = ("obs", "action", "reward", "next_obs", "terminated", "truncated")
HEADER = ("format", "env_id", "obs_dim", "act_dim", "episodes")
HOW = "a file written by ddpg-jax evaluate RUN --save-transitions FILE"


def save_demos(path: str | Path, env_id: str, episodes: list[dict[str, np.ndarray]]) -> Path:
    """Writes ``episodes`` (each a dict of ``FIELDS``, leaves ``[T, ...]``) to ``path``,
    atomically, one episode after the other."""
    path = Path(path)
    arrays = {name: np.concatenate([np.asarray(e[name], np.float32) for e in episodes])
              for name in FIELDS}
    header = {"format": np.asarray(FORMAT), "env_id": np.asarray(env_id),
              "obs_dim": np.asarray(arrays["obs"].shape[1]),
              "act_dim": np.asarray(arrays["action"].shape[1]),
              "episodes": np.asarray(len(episodes))}
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:  # a file object: np.savez adds no ".npz" to it
        np.savez(f, **header, **arrays)
    return path


def read_demos(path: str | Path, env_id: str, obs_dim: int, act_dim: int,
               max_items: int) -> dict[str, Any]:
    """The transitions of a demonstration file, checked for ``env_id``'s shapes.

    Args:
      path: the ``.npz`` file.
      env_id: the environment the run trains on; the file must be of it.
      obs_dim, act_dim: its flat sizes.
      max_items: the most transitions the replay buffer can keep for demos.

    Returns:
      ``FIELDS`` as float32 arrays and ``episodes``, the number of episodes.

    Raises:
      ValueError: one line naming the file: missing or unreadable, not a demo file,
        another environment or shapes, non-finite values, actions outside [-1, 1], or
        more transitions than ``max_items``.
    """
    where = f"demos={str(path)!r}"
    if not Path(path).is_file():
        raise ValueError(f"{where} is not a file; allowed: {HOW}")
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{where} cannot be read as .npz ({e}); allowed: {HOW}") from None
    missing = [k for k in (*HEADER, *FIELDS) if k not in data]
    if missing or str(data["format"]) != FORMAT:
        raise ValueError(f"{where} is not a demo file (missing {', '.join(missing) or 'format'}); "
                         f"allowed: {HOW}")
    if str(data["env_id"]) != env_id:
        raise ValueError(f"{where} holds transitions of {str(data['env_id'])!r}; allowed: a demo "
                         f"file of {env_id!r}, the run's env_id")
    _check_shapes(where, data, obs_dim, act_dim)
    n = data["reward"].shape[0]
    if not 1 <= n <= max_items:
        raise ValueError(f"{where} holds {n} transitions; allowed: 1 to {max_items} (buffer_size "
                         "minus n_step: the agent keeps slots of its own)")
    for name in FIELDS:
        if not np.all(np.isfinite(data[name])):
            bad = int(np.sum(~np.isfinite(data[name])))
            raise ValueError(f"{where} has {bad} non-finite values in {name!r}; allowed: finite numbers")
    if np.any(np.abs(data["action"]) > 1.0):
        raise ValueError(f"{where} has actions outside [-1, 1]; allowed: the actor's unscaled actions")
    for name in ("terminated", "truncated"):
        if not np.all((data[name] == 0) | (data[name] == 1)):
            raise ValueError(f"{where} has {name!r} values other than 0 and 1; allowed: 0 or 1")
    out: dict[str, Any] = {name: np.asarray(data[name], np.float32) for name in FIELDS}
    out["episodes"] = int(data["episodes"])
    return out


def _check_shapes(where: str, data: dict[str, np.ndarray], obs_dim: int, act_dim: int) -> None:
    n = data["reward"].shape[0] if data["reward"].ndim == 1 else -1
    expected = {"obs": (n, obs_dim), "next_obs": (n, obs_dim), "action": (n, act_dim),
                "reward": (n,), "terminated": (n,), "truncated": (n,)}
    for name, shape in expected.items():
        if data[name].shape != shape:
            raise ValueError(f"{where} has {name!r} of shape {data[name].shape}; allowed: "
                             f"{shape} for this environment (obs_dim {obs_dim}, act_dim {act_dim})")
