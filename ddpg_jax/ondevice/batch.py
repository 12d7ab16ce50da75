"""The runs of one compiled call: configs from seeds and value lists, their names, the
float hyperparameters that may differ between them, and the memory they need together."""

from __future__ import annotations

import itertools
from typing import Any

from ddpg_jax.config import Config
from ddpg_jax.hyperparams import FLOAT_FIELDS, stack_hyperparams
from ddpg_jax.resources import memory_parts, over_budget

# The fields a batch may vary: the float hyperparameters, carried as arrays in the train
# state. Every other field (sizes, buffer, schedule) is the same for all runs of a call.
HYPER_FIELDS = FLOAT_FIELDS


def parse_seeds(text: str) -> list[int]:
    """``"0-7"``, ``"0,3,5"`` or ``"0-3,8"`` -> the seeds, in order, without repeats.

    Raises:
      ValueError: naming ``seeds`` and what is allowed.
    """
    seeds: list[int] = []
    try:
        for part in str(text).split(","):
            lo, _, hi = part.strip().partition("-")
            first, last = int(lo), int(hi) if hi else int(lo)
            if first < 0 or last < first:
                raise ValueError
            seeds += [s for s in range(first, last + 1) if s not in seeds]
    except ValueError:
        raise ValueError(f"seeds={text!r} is invalid; allowed: e.g. 0-7, 0,3,5 or 0-3,8 "
                         "(non-negative integers, ranges low-high)") from None
    return seeds


def parse_values(name: str, text: str) -> list[float]:
    """``"1e-4,3e-4"`` -> ``[1e-4, 3e-4]`` for the field ``name``."""
    try:
        values = [float(v) for v in str(text).split(",") if v.strip()]
    except ValueError:
        values = []
    if not values:
        raise ValueError(f"{name}={text!r} is invalid; allowed: a number or a comma-separated "
                         "list of numbers, e.g. 1e-4,3e-4")
    return values


def combinations(base: Config, seeds: list[int], values: dict[str, list[float]]) -> tuple[list[Config], list[str]]:
    """One config per (values combination, seed), seeds innermost, and each run's name:
    ``seed{S}`` followed by ``-{field}{value}`` for each field given several values."""
    varying = [name for name, vals in values.items() if len(vals) > 1]
    configs, names = [], []
    for combo in itertools.product(*values.values()):
        chosen = dict(zip(values, combo, strict=True))
        for seed in seeds:
            configs.append(base.replace(seed=seed, **chosen))
            names.append(f"seed{seed}" + "".join(f"-{n}{chosen[n]:g}" for n in varying))
    return configs, names


def check_batch(configs: list[Config]) -> Config:
    """The batch's shared config (the first); raises unless the others differ from it only
    in ``seed`` and ``HYPER_FIELDS``."""
    if not configs:
        raise ValueError("runs=0 is invalid; allowed: at least one seed")
    base = configs[0].to_dict()
    for config in configs[1:]:
        for name, value in config.to_dict().items():
            if name not in ("seed", *HYPER_FIELDS) and value != base[name]:
                raise ValueError(
                    f"{name} differs between runs of one on-device call ({base[name]!r} and "
                    f"{value!r}); allowed to differ: seed, {', '.join(HYPER_FIELDS)}")
    return configs[0]


def stacked_hyperparams(configs: list[Config]) -> Any:
    """The float hyperparameters as stacked arrays for vmap, or None where all runs share
    the config's values (then ``ts.init(key)`` carries them)."""
    first = configs[0]
    varying = [n for n in HYPER_FIELDS if any(getattr(c, n) != getattr(first, n) for c in configs)]
    if not varying:
        return None
    return stack_hyperparams(configs)


def check_memory(config: Config, runs: int, obs_dim: int, act_dim: int,
                 available: int | None) -> None:
    """Refuses a batch that cannot fit in ``available`` bytes, naming the field to shrink
    (or the number of runs).

    Raises:
      ValueError: the total is over 80% of ``available``.
    """
    found = over_budget(config, memory_parts(config, obs_dim, act_dim, runs), available)
    if not found:
        return
    field, shown, total = found
    raise ValueError(
        f"{field}={shown} is invalid for {runs} on-device runs: they would need about "
        f"{total / 2**30:.1f} GiB of memory (one replay buffer per run), "
        f"{available / 2**30:.1f} GiB are available; allowed: a smaller {field}, or fewer runs "
        "(--seeds, value lists)"
    )
