"""Memory estimates: sizes that cannot fit in this machine's memory are refused before
any work starts, naming the field or flag to shrink."""

from __future__ import annotations

import os

from ddpg_jax.config import Config
from ddpg_jax.envs import EnvSpec


def available_memory() -> int | None:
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


# The process's own resident memory before any run's arrays: Python, jax, flax,
# gymnasium, XLA's compiler and the compiled segments (measured: docs/benchmarks.md,
# "Memory", with a margin).
PROCESS_BYTES = 640 * 2**20


def memory_parts(config: Config, obs_dim: int, act_dim: int, runs: int = 1, *,
                 on_device: bool = False) -> dict[str, int]:
    """Bytes ``runs`` runs of ``config`` need besides the process (``PROCESS_BYTES``), by
    the field that sizes each part: an upper estimate of the buffer, eight float32 copies
    of the parameters (online, target, two Adam moments, gradients, updates, ...) and a
    dozen batch-sized activations per hidden unit. ``on_device``: a batch of the device
    loop holds its carry (buffer, parameters, targets, moments) twice more: the copy XLA
    makes of it for a segment's loop, and the host copy the driver keeps after each
    segment (measured: docs/benchmarks.md, "Memory")."""
    o, a = obs_dim, act_dim
    hidden = config.hidden_sizes

    def mlp(n_in: int, n_out: int) -> int:
        sizes = (n_in, *hidden, n_out)
        return sum(i * j + j for i, j in zip(sizes[:-1], sizes[1:], strict=True))

    # Bytes per slot: obs and next_obs (a pixel run's as 8-bit levels: replay.levels), and
    # in float32 action, reward, terminated, episode_end, and for prioritized replay about
    # 8/7 sum-tree nodes (rounded up to 2).
    obs_bytes = 1 if config.pixels else 4
    slot = 2 * o * obs_bytes + 4 * (a + 3 + 2 * (config.buffer == "prioritized"))
    carries = 3 if on_device else 1
    return {
        "buffer_size": runs * carries * config.buffer_size * slot,
        "hidden_sizes": runs * 4 * (8 + 4 * (carries - 1)) * (mlp(o, a) + mlp(o + a, 1)),
        "batch_size": runs * 4 * 12 * config.batch_size * (sum(hidden) + o + a),
    }


def memory_estimate(config: Config, obs_dim: int, act_dim: int, runs: int = 1, *,
                    on_device: bool = False) -> int:
    """Bytes of the process at its peak: ``PROCESS_BYTES`` and ``memory_parts``."""
    return PROCESS_BYTES + sum(memory_parts(config, obs_dim, act_dim, runs, on_device=on_device).values())


def over_budget(config: Config, parts: dict[str, int], available: int | None) -> tuple[str, str, int] | None:
    """``(field, its value as shown, total bytes)`` where ``parts`` and the process
    (``PROCESS_BYTES``) exceed 80% of ``available`` (the field of the largest part), else
    None."""
    total = PROCESS_BYTES + sum(parts.values())
    if available is None or total <= 0.8 * available:
        return None
    field = max(parts, key=parts.get)
    value = getattr(config, field)
    shown = list(value) if isinstance(value, tuple) else value
    return field, str(shown)[:60], total


def check_resources(config: Config, spec: EnvSpec) -> None:
    """Refuses a training run whose sizes cannot fit in memory, naming the field to shrink.

    Raises:
      ValueError: the estimate (``memory_parts``) exceeds 80% of the available memory.
    """
    available = available_memory()
    found = over_budget(config, memory_parts(config, spec.obs_dim, spec.act_dim), available)
    if found:
        field, shown, total = found
        raise ValueError(
            f"{field}={shown} is invalid: the run would need about {total / 2**30:.1f} "
            f"GiB of memory (obs_dim {spec.obs_dim}, act_dim {spec.act_dim}), "
            f"{available / 2**30:.1f} GiB are available; "
            "allowed: a smaller buffer_size, hidden_sizes or batch_size"
        )



# An evaluation keeps one environment per episode: a classic-control one holds a few KiB
# (Pendulum-v1 about 6); this leaves room for larger ones.
EVAL_BYTES_PER_EPISODE = 64 * 2**10


def check_eval_resources(episodes: int, spec: EnvSpec) -> None:
    """Refuses an evaluation of ``episodes`` lockstep episodes that cannot fit in memory.

    Raises:
      ValueError: naming ``episodes``.
    """
    total = episodes * (EVAL_BYTES_PER_EPISODE + 8 * 8 * (spec.obs_dim + spec.act_dim))
    available = available_memory()
    if available is not None and total > 0.8 * available:
        raise ValueError(
            f"episodes={episodes} is invalid: the evaluation would need about "
            f"{total / 2**30:.1f} GiB of memory, {available / 2**30:.1f} GiB are available; "
            "allowed: fewer episodes"
        )
