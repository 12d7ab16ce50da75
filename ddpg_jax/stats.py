"""Statistics across seeds: medians with interquartile bands, the interquartile mean, and
the first step a learning curve reaches a level."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def quantile_band(curves: np.ndarray, lo: float = 0.25, hi: float = 0.75):
    """Per-column median and [lo, hi] quantiles of ``curves: [seeds, points]``."""
    curves = np.asarray(curves, np.float64)
    return (np.median(curves, axis=0), np.quantile(curves, lo, axis=0),
            np.quantile(curves, hi, axis=0))


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50% of ``values`` (Agarwal et al., 2021)."""
    v = np.sort(np.asarray(values, np.float64).ravel())
    n = v.size
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    return float(v[lo:hi].mean()) if hi > lo else float(v.mean())


def first_step_at_or_above(steps: Sequence[int], returns: Sequence[float], level: float) -> int | None:
    """The step of the first evaluation with return >= ``level`` (None if never): the
    "steps to -200" of a learning curve."""
    for s, r in zip(steps, returns):
        if r >= level:
            return int(s)
    return None
