"""What ``ddpg-jax info`` reports: package versions, JAX's devices, the compilation cache and
the environments each loop runs.

Versions come from the installed distributions' metadata, so a package is never imported
to learn its version (torch, in particular, is slow to import and optional).
"""

from __future__ import annotations

from importlib import metadata
from typing import Any

from ddpg_jax import compile_cache

PACKAGES = ("ddpg_jax", "jax", "jaxlib", "ml_dtypes", "flax", "optax", "gymnasium", "numpy",
            "torch", "tensorboardX")


def versions() -> dict[str, str | None]:
    """The installed version of each of ``PACKAGES`` (None when it is not installed)."""
    found: dict[str, str | None] = {}
    for name in PACKAGES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def environments() -> dict[str, list[str]]:
    """Loop -> the environments it runs: the host loop runs any Gymnasium id that
    ``envs.make_env`` accepts, the device loop the ids with a JAX environment
    (``envs.JAX_ENVS``; a pixel id as its base id with ``--pixels``), each with the command
    that installs what it needs where that is missing."""
    from ddpg_jax.envs import JAX_ENVS
    from ddpg_jax.envs.registry import missing_install
    from ddpg_jax.pixel_format import base_id

    def listed(env_id: str) -> str:
        if base_id(env_id) is not None:
            return f"{base_id(env_id)} --pixels"
        command = missing_install(env_id)
        return env_id if command is None else f"{env_id} (needs: {command})"

    return {"host loop": ["any Gymnasium id with a flat Box action and observation space"],
            "device loop": [listed(env_id) for env_id in JAX_ENVS]}


def collect() -> dict[str, Any]:
    """Versions, JAX's default backend and devices, the compilation-cache directory and the
    environments of each loop (``environments``)."""
    import jax

    cache = compile_cache.cache_dir()
    return {
        "versions": versions(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "compilation_cache": None if cache is None else str(cache),
        "environments": environments(),
    }
