"""The format of pixel observations and the ids of pixel environments (``envs.pixels``
builds them), in a module that imports nothing of the package, nor gymnasium: ``Config``
names a run's Gymnasium id and ``agent`` sizes its encoder from it.

An observation is the last ``FRAMES`` rendered frames, grayscale, ``SIZE`` x ``SIZE``,
flattened: ``[SIZE * SIZE * FRAMES]``, each value a gray level ``l`` in 0..255 as
``float32(l) / LEVELS``.
"""

from __future__ import annotations

SIZE = 84
FRAMES = 3
LEVELS = 255  # a frame's values are l / LEVELS for its gray levels l in 0..LEVELS
NAMESPACE = "ddpg_jax"
_SUFFIX = "-pixels"


def level_values():
    """``[LEVELS + 1]`` float32: each gray level's observation value, ``float32(l) / LEVELS``
    (what the host path's division makes; the JAX renderer and the replay buffer read it)."""
    import numpy as np  # here, so that importing this module imports nothing

    return np.arange(LEVELS + 1, dtype=np.float32) / np.float32(LEVELS)


def pixels_id(env_id: str) -> str:
    """The Gymnasium id of ``env_id`` seen through its frames (``Name-vN`` -> ``ddpg_jax/Name-pixels-vN``)."""
    name, sep, version = env_id.rpartition("-v")
    if not sep or not version.isdigit():
        name, version = env_id, ""
    return f"{NAMESPACE}/{name}{_SUFFIX}" + (f"-v{version}" if version else "")


def base_id(env_id: str) -> str | None:
    """The environment behind a ``pixels_id`` (None for any other id)."""
    if not env_id.startswith(NAMESPACE + "/"):
        return None
    name, sep, version = env_id.removeprefix(NAMESPACE + "/").rpartition("-v")
    if not sep or not version.isdigit():
        name, version = env_id.removeprefix(NAMESPACE + "/"), ""
    if not name.endswith(_SUFFIX):
        return None
    return name.removesuffix(_SUFFIX) + (f"-v{version}" if version else "")
