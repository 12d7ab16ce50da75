"""The command line's list syntaxes: ``--seeds 0-7`` (``seed_ranges``, shared with sweep
files) and a float field's comma-separated values, ``--actor-lr 1e-4,3e-4``."""

from __future__ import annotations

from ddpg_jax.seed_ranges import parse_seeds

__all__ = ["batch_summary", "parse_seeds", "parse_values"]


def parse_values(name: str, text: str) -> list[float]:
    """``"1e-4,3e-4"`` -> ``[1e-4, 3e-4]`` for the field ``name``.

    Raises:
      ValueError: one line naming the field: an empty item, an item that is not a number,
        or a value given twice.
    """
    allowed = "allowed: a number or a comma-separated list of distinct numbers, e.g. 1e-4,3e-4"
    try:
        values = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise ValueError(f"{name}={text!r} is invalid; {allowed}") from None
    if len(set(values)) < len(values):
        raise ValueError(f"{name}={text!r} gives a value twice; {allowed}")
    return values


def batch_summary(results: list[dict], eval_episodes: int, what: str, root) -> str:
    """The last line of a batched ``train``: the runs' median final evaluation and their
    aggregate rate (``what``: where the runs ran, e.g. "on the device")."""
    import statistics

    median = statistics.median(r["mean_return"] for r in results)
    rate = results[0]["steps_per_second"]
    return (f"{len(results)} runs {what}: median final eval {median:.1f} ({eval_episodes} "
            f"episodes each); {'n/a' if rate is None else format(rate * len(results), '.0f')} "
            f"env steps/s in all; wrote {root}")
