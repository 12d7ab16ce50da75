"""The replay settings' checks and derived values, for ``Config`` and the buffer factories.

This module imports nothing of the package (nor jax), so ``config`` can use it without
importing ``replay``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def discount_powers(gamma: float, n_step: int) -> np.ndarray:
    """``[γ^0, γ^1, ..., γ^n]`` in float64 (cast once to the data's dtype where used)."""
    return np.asarray([gamma**k for k in range(n_step + 1)], np.float64)


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def check_n_step(n_step: Any, capacity: int, capacity_name: str | None = None) -> None:
    """Raises ``ValueError`` unless ``1 <= n_step <= capacity``.

    Args:
      n_step: n of the n-step returns.
      capacity: the buffer's capacity.
      capacity_name: the config field that holds the capacity (None: a factory's
        ``capacity`` argument), for the message.
    """
    if not _is_int(n_step) or n_step < 1:
        raise ValueError(f"n_step={n_step!r} is invalid; allowed: an integer >= 1")
    if n_step > capacity:
        if capacity_name:
            raise ValueError(f"n_step={n_step!r} is larger than {capacity_name}={capacity!r}; "
                             f"allowed: n_step <= {capacity_name}")
        raise ValueError(f"n_step={n_step!r} is larger than the capacity {capacity!r}; "
                         "allowed: n_step <= capacity")


def check_demo_size(demo_size: Any, capacity: int, n_step: int = 1) -> None:
    """Raises ``ValueError`` unless ``0 <= demo_size <= capacity - n_step``: the
    demonstrations leave the agent at least one n-step window of slots."""
    if not _is_int(demo_size) or not 0 <= demo_size <= capacity - n_step:
        raise ValueError(f"demo_size={demo_size!r} is invalid; allowed: an integer in "
                         f"[0, {max(capacity - n_step, 0)}] (buffer capacity {capacity} minus n_step "
                         f"{n_step}: the agent's own slots)")


FLOAT32_TINY = 1.1754943508222875e-38  # float32's smallest normal number
FLOAT32_MAX = 3.4028234663852886e38


def check_per(alpha: float, beta0: float, beta_steps: int, eps: float = 1e-6, prefix: str = "",
              capacity: int | None = None) -> None:
    """Raises ``ValueError`` naming the first invalid PER setting.

    Args:
      alpha, beta0, beta_steps, eps: PER's α, β at step 0, updates over which β rises to
        1, and the ε added to |δ|.
      prefix: how the names are spelled where they came from (``"per_"`` for ``Config``).
      capacity: the buffer's capacity; with it, α is also bounded by what the float32 sum
        tree can represent (``per_alpha_max``).
    """
    if not alpha >= 0.0:
        raise ValueError(f"{prefix}alpha={alpha!r} is invalid; allowed: a number >= 0")
    if not 0.0 <= beta0 <= 1.0:
        raise ValueError(f"{prefix}beta0={beta0!r} is invalid; allowed: a number in [0, 1]")
    if not _is_int(beta_steps) or beta_steps < 1:
        raise ValueError(f"{prefix}beta_steps={beta_steps!r} is invalid; allowed: an integer >= 1")
    if not eps >= FLOAT32_TINY:
        # A priority of 0 is never drawn again, so its TD error could never be refreshed;
        # a smaller ε is 0 (or subnormal) in float32.
        raise ValueError(f"{prefix}eps={eps!r} is invalid; allowed: a number >= "
                         f"{FLOAT32_TINY:.4g} (float32's smallest normal)")
    if capacity is not None and alpha > (limit := per_alpha_max(eps, capacity)):
        raise ValueError(
            f"{prefix}alpha={alpha!r} is invalid; allowed: a number in [0, {limit:.4g}] (for "
            f"{prefix}eps={eps:g}: the smallest priority {prefix}eps^{prefix}alpha must stay a "
            "normal float32, and the sum tree's leaves below its cap)")


def per_alpha_max(eps: float, capacity: int) -> float:
    """The largest α at which the smallest priority ``ε^α`` is representable in the sum
    tree: at least float32's smallest normal (else an item with |δ| ≈ 0 can never be drawn
    again, and with α = 1e30 almost none can), and below the leaf cap
    ``FLOAT32_MAX / (2 · capacity)`` (else every leaf saturates and PER is uniform)."""
    log_eps = math.log(eps)
    if log_eps < 0:
        return math.log(FLOAT32_TINY) / log_eps
    if log_eps > 0:
        return math.log(FLOAT32_MAX / (2 * capacity)) / log_eps
    return math.inf
