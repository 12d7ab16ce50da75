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


def bootstrap_ci(values, statistic=np.mean, *, reps: int = 2000, level: float = 0.95,
                 seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of ``statistic`` over ``values`` (runs,
    resampled with replacement); ``(v, v)`` for a single value.

    Kept here rather than taken from ``rliable``: rliable 1.2.0 does not import with
    pandas 3 (its ``arch`` dependency), and the two functions below are what we use of it.
    """
    v = np.asarray(values, np.float64).ravel()
    if v.size < 2:
        return (float(v[0]), float(v[0])) if v.size else (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, v.size, size=(reps, v.size))
    stats = np.array([statistic(v[i]) for i in idx])
    alpha = (1.0 - level) / 2
    return float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))


def iqm_curve_band(curves, *, reps: int = 2000, level: float = 0.95, seed: int = 0):
    """IQM across runs at each point of ``curves: [runs, points]``, with the stratified
    bootstrap band of Agarwal et al. (2021): runs are resampled with replacement within
    each task (here one task, so over runs), whole curves at a time.

    Returns ``(iqm [points], low [points], high [points])``.
    """
    c = np.asarray(curves, np.float64)
    point = np.array([iqm(c[:, j]) for j in range(c.shape[1])])
    if c.shape[0] < 2:
        return point, point.copy(), point.copy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, c.shape[0], size=(reps, c.shape[0]))
    boot = np.sort(c[idx], axis=1)  # [reps, runs, points], sorted over runs
    n = c.shape[0]
    lo, hi = int(np.floor(0.25 * n)), int(np.ceil(0.75 * n))
    stats = boot[:, lo:hi].mean(axis=1) if hi > lo else boot.mean(axis=1)
    alpha = (1.0 - level) / 2
    return point, np.quantile(stats, alpha, axis=0), np.quantile(stats, 1 - alpha, axis=0)
