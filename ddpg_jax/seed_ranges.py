"""The seed-list syntax shared by ``train --seeds`` and sweep files: ``"0-7"``, ``"0,3,5"``
or ``"0-3,8"``. It imports nothing of the package."""

from __future__ import annotations

MAX_SEEDS = 10_000  # a typo such as 0-10000000 would otherwise build millions of runs
_ALLOWED = "allowed: e.g. 0-7, 0,3,5 or 0-3,8 (non-negative integers, ranges low-high, each seed once)"


def parse_seeds(text: str) -> list[int]:
    """The seeds ``text`` names, in its order.

    Raises:
      ValueError: one line naming ``seeds``, the text, what is wrong with it (empty, an
        open or reversed range, a seed named twice, too many) and what is allowed.
    """
    text = str(text)
    if not text.strip():
        raise ValueError(f"seeds={text!r} is empty; {_ALLOWED}")
    seeds: list[int] = []
    for part in text.split(","):
        first, last = _range(text, part.strip())
        if len(seeds) + last - first + 1 > MAX_SEEDS:
            raise ValueError(f"seeds={text!r} names more than {MAX_SEEDS} seeds; {_ALLOWED}")
        seeds += range(first, last + 1)
    seen: set[int] = set()
    for seed in seeds:
        if seed in seen:
            raise ValueError(f"seeds={text!r} names seed {seed} twice; {_ALLOWED}")
        seen.add(seed)
    return seeds


def _range(text: str, part: str) -> tuple[int, int]:
    """``"3"`` -> (3, 3), ``"0-7"`` -> (0, 7)."""
    low, dash, high = part.partition("-")
    if dash and not (low.strip() and high.strip()):
        raise ValueError(f"seeds={text!r} has the open range {part!r}; {_ALLOWED}")
    try:
        first = int(low)
        last = int(high) if dash else first
    except ValueError:
        raise ValueError(f"seeds={text!r} is invalid at {part!r}; {_ALLOWED}") from None
    if first < 0 or last < first:
        raise ValueError(f"seeds={text!r} is invalid at {part!r}; {_ALLOWED}")
    return first, last
