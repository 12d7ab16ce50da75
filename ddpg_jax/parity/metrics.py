"""How the parity checks measure a difference, and what they allow.

A difference is measured per array, with the torch reference ``b`` as the scale::

    abs = max|a - b|        rel = max|a - b| / max(max|b|, tiny)

``tiny`` is the smallest normal float64 (so two zero arrays have rel 0). It is the
largest error against the size of the whole array, not an elementwise ratio, so entries
near zero do not blow it up.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.agent import AgentState
from ddpg_jax.errors import ParityError  # noqa: F401 (importable from here too)

DTYPES = ("float32", "float64")

TOLERANCES: dict[str, dict[str, float]] = {
    # max rel allowed: the outputs of the shared initial state, after one update,
    # after N updates, and of per-episode returns in a training run. Training amplifies
    # rounding: a float32 run of 2 000 steps drifts to ~2e-3 by its tenth episode, so its
    # bound is a loose sanity check; float64 is the run that is compared in earnest.
    "float32": {"forward": 1e-6, "one": 1e-5, "many": 1e-4, "episode": 1e-2},
    "float64": {"forward": 1e-12, "one": 1e-12, "many": 1e-10, "episode": 1e-3},
}

# The share of prioritized draws that may land on another slot in torch than in JAX.
# The torch reference searches one cumulative sum, JAX a sum tree: their partial sums
# round differently, so a target within rounding of a boundary between two slots can go
# either way. In float64 that takes a target within ~1e-16 of a boundary (none in the
# tests); in float32, within ~1e-7 relative of the total.
SLOT_MISMATCH_SHARE = {"float32": 1e-3, "float64": 0.0}

RELATIVE = "rel = max|jax - torch| / max(max|torch|, tiny)"

# AgentState fields -> the names the tables use.
_GROUPS = {"actor_params": "actor", "critic_params": "critic", "actor_opt": "actor_adam",
           "critic_opt": "critic_adam", "step": "updates"}


@dataclasses.dataclass
class Row:
    """One compared quantity: ``stages[k] = (abs, rel)`` after ``k`` updates."""

    name: str
    stages: dict[int, tuple[float, float]]


def difference(a: Any, b: Any) -> tuple[float, float]:
    """``(max|a - b|, max|a - b| / max(max|b|, tiny))`` of two arrays of one shape; ``b`` is
    the reference."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ParityError(f"shapes differ: {a.shape} (JAX) vs {b.shape} (torch)")
    if a.size == 0:
        return 0.0, 0.0
    err = float(np.max(np.abs(a - b)))
    if not math.isfinite(err):
        return math.inf, math.inf
    scale = max(float(np.max(np.abs(b))), float(np.finfo(np.float64).tiny))
    return err, err / scale


def _name(path: tuple[Any, ...]) -> str:
    parts = []
    for entry in path:
        if isinstance(entry, jax.tree_util.GetAttrKey):
            parts.append(_GROUPS.get(entry.name, entry.name) if not parts else entry.name)
        elif isinstance(entry, jax.tree_util.DictKey):
            parts.append(str(entry.key))
        # SequenceKey: the position in optax's chain, which names nothing.
    return ".".join(parts)


def flatten_state(state: AgentState) -> dict[str, np.ndarray]:
    """Every array of an agent state under a readable name, from its key paths
    (``actor.fc1.kernel``, ``critic_target.fc2.bias``, ``actor_adam.nu.fc1.kernel``,
    ``critic_adam.count``, ``updates``), in the state's own order. With twin critics a
    ``critic*`` array holds both (``[2, ...]``, as the state stacks them)."""
    leaves, _ = jax.tree_util.tree_flatten_with_path(state)
    return {_name(path): np.array(leaf) for path, leaf in leaves}


def torch_modules():
    """``(torch, torch_ref, convert)``; raises ``ValueError`` naming the install line."""
    try:
        import torch

        from ddpg_jax import torch_ref
        from ddpg_jax.torch_ref import convert
    except ImportError as e:
        raise ValueError(
            f"parity needs PyTorch ({e}); install its CPU build with `pip install torch==2.13.0 "
            "--index-url https://download.pytorch.org/whl/cpu`") from None
    return torch, torch_ref, convert


@contextlib.contextmanager
def precision(dtype: str) -> Iterator[tuple[Any, Any]]:
    """Yields ``(jax dtype, torch dtype)``; float64 turns on ``jax_enable_x64`` for the
    block only, and torch runs on one thread (small matmuls on a busy CPU are far slower
    with more)."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype={dtype!r} is invalid; allowed: {', '.join(DTYPES)}")
    torch, _, _ = torch_modules()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with jax.enable_x64(dtype == "float64"):
            yield jnp.dtype(dtype), getattr(torch, dtype)
    finally:
        torch.set_num_threads(threads)
