"""JAX's persistent compilation cache, kept in the user's cache directory.

XLA compiles every jitted function of a run (the state init, the fused train step, the
first action, the policy) before the first step, seconds per run on a small CPU
(docs/benchmarks.md, Start-up time). With the cache on, a later run of the same shapes
(same config sizes, same jax and XLA flags) loads the executables from disk instead. The
cache holds compiled code only, so it changes no number a run computes.

Where it lives, first match wins:

1. the ``--compile-cache DIR`` flag of ``ddpg-jax train`` / ``evaluate``;
2. the environment variable ``DDPG_JAX_CACHE_DIR``;
3. JAX's own ``JAX_COMPILATION_CACHE_DIR``, when it is set;
4. ``$XDG_CACHE_HOME/ddpg_jax/jax-compilation-cache``;
5. ``~/.cache/ddpg_jax/jax-compilation-cache``.

The value ``off`` (as the flag or the variable) turns the cache off.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

ENV_VAR = "DDPG_JAX_CACHE_DIR"  # (JAX_COMPILATION_CACHE_DIR is JAX's own)
OFF = "off"
SUBDIR = Path("ddpg_jax") / "jax-compilation-cache"


def cache_dir(override: str | os.PathLike | None = None) -> Path | None:
    """The cache directory to use, or None when the cache is off (see the module docstring)."""
    value = os.fspath(override) if override is not None else os.environ.get(ENV_VAR) or None
    if value is not None:
        return None if value.strip().lower() == OFF else Path(value).expanduser()
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return Path(os.environ["JAX_COMPILATION_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / SUBDIR


def enable(override: str | os.PathLike | None = None) -> Path | None:
    """Points JAX's persistent compilation cache at ``cache_dir(override)``.

    Every executable is cached, however short its compile (JAX's default skips those
    under one second, and most of a run's compile faster than that). Call it before the first
    compilation; it is a no-op when the cache is off.

    Returns:
      The cache directory, or None when the cache is off or cannot be created (then
      with a warning).
    """
    path = cache_dir(override)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        # A cache is an optimisation: without one a run compiles, as it would anyway.
        warnings.warn(f"compilation cache {str(path)!r} cannot be created ({e.strerror or e}); "
                      f"running without it ({ENV_VAR}=off silences this)", stacklevel=2)
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
