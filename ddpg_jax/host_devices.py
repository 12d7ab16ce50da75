"""How many host (CPU) devices the batched loops ask XLA for. It imports nothing of the
package, nor jax: the count must be in ``XLA_FLAGS`` before jax is imported.

XLA's CPU backend makes one device unless ``XLA_FLAGS`` holds
``--xla_force_host_platform_device_count=N``; the on-device loop shards a chunk's runs
axis over the devices there are (``ondevice.scan.runs_sharding``), which is what puts a
second core to work from one process. ``configure()`` adds the flag with the count
``host_device_count`` picks (the measurement it follows is in docs/benchmarks.md,
"Chunks and host devices"), unless the user's ``XLA_FLAGS`` already sets one, jax is
already imported, or ``JAX_PLATFORMS`` names another platform first (a GPU or TPU).
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import MutableMapping
from typing import NamedTuple

FLAG = "--xla_force_host_platform_device_count"
MAX_HOST_DEVICES = 2  # the most that was measured to pay (docs/benchmarks.md)


class Choice(NamedTuple):
    """``devices``: the host device count in force (None: XLA's default, one); ``reason``:
    why, in a few words for ``ddpg-jax info``; ``set``: whether ``configure`` added it."""

    devices: int | None
    reason: str
    set: bool = False


def host_device_count(cores: int) -> int:
    """The host devices for a batch on ``cores`` cores: one per core, at most
    ``MAX_HOST_DEVICES``."""
    return max(1, min(cores, MAX_HOST_DEVICES))


def available_cores() -> int:
    """The cores this process may run on (its affinity, where the system reports one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def choose(environ: MutableMapping[str, str], cores: int, jax_imported: bool = False) -> Choice:
    """What ``configure`` does under ``environ`` (a mapping like ``os.environ``)."""
    found = re.search(FLAG + r"=(\d+)", environ.get("XLA_FLAGS", ""))
    if found:
        return Choice(int(found.group(1)), "set by XLA_FLAGS")
    if jax_imported:
        return Choice(None, "jax was imported before the count could be set")
    platforms = environ.get("JAX_PLATFORMS", "").strip()
    if platforms and platforms.split(",")[0].strip().lower() != "cpu":
        return Choice(None, f"JAX_PLATFORMS={platforms}: not the CPU")
    n = host_device_count(cores)
    return Choice(n, f"chosen: {cores} core{'s' if cores != 1 else ''}; XLA_FLAGS not set",
                  set=n > 1)


def configure(environ: MutableMapping[str, str] | None = None, cores: int | None = None,
              jax_imported: bool | None = None) -> Choice:
    """Adds ``FLAG=N`` to ``environ["XLA_FLAGS"]`` (default: ``os.environ``) where
    ``choose`` says so, keeping the flags already there; call it before jax is imported
    (``jax_imported``, default: whether this process has). Child processes inherit the
    flag with the environment."""
    environ = os.environ if environ is None else environ
    if jax_imported is None:
        jax_imported = "jax" in sys.modules
    choice = choose(environ, available_cores() if cores is None else cores, jax_imported)
    if choice.set:
        environ["XLA_FLAGS"] = f"{environ.get('XLA_FLAGS', '')} {FLAG}={choice.devices}".strip()
    return choice


def describe(choice: Choice) -> str:
    """``"2 (chosen: 2 cores; XLA_FLAGS not set)"``, for ``ddpg-jax info``."""
    return f"{choice.devices or 1} ({choice.reason})"
