"""The runs of one compiled call: configs from seeds and value lists, their names, the
float hyperparameters that may differ between them (``hyperparams.check_same_structure``
checks the rest is shared), and the memory they need together."""

from __future__ import annotations

import itertools
from typing import Any

from ddpg_jax.config import Config
from ddpg_jax.hyperparams import FLOAT_FIELDS, stack_hyperparams
from ddpg_jax.resources import memory_parts, over_budget

# The fields a batch may vary: the float hyperparameters, carried as arrays in the train
# state. Every other field (sizes, buffer, schedule) is the same for all runs of a call.
HYPER_FIELDS = FLOAT_FIELDS


def combinations(base: Config, seeds: list[int], values: dict[str, list[float]]) -> tuple[list[Config], list[str]]:
    """One config per (values combination, seed), seeds innermost, and each run's name:
    ``seed{S}`` followed by ``-{field}{value}`` for each field given several values, the
    value in Python's shortest round-trip form (``repr``), so distinct values get distinct
    names.

    Raises:
      ValueError: a seed or a field's value is given twice (two runs would be one).
    """
    if len(set(seeds)) < len(seeds):
        raise ValueError(f"seeds={seeds!r} names a seed twice; allowed: each seed once")
    for name, vals in values.items():
        if len(set(vals)) < len(vals):
            raise ValueError(f"{name}={','.join(map(repr, vals))} gives a value twice; allowed: "
                             "each value once")
    varying = [name for name, vals in values.items() if len(vals) > 1]
    configs, names = [], []
    for combo in itertools.product(*values.values()):
        chosen = dict(zip(values, combo, strict=True))
        for seed in seeds:
            configs.append(base.replace(seed=seed, **chosen))
            names.append(f"seed{seed}" + "".join(f"-{n}{float(chosen[n])!r}" for n in varying))
    return configs, names


def stacked_hyperparams(configs: list[Config]) -> Any:
    """The float hyperparameters as stacked arrays for vmap, or None where all runs share
    the config's values (then ``ts.init(key)`` carries them)."""
    first = configs[0]
    varying = [n for n in HYPER_FIELDS if any(getattr(c, n) != getattr(first, n) for c in configs)]
    if not varying:
        return None
    return stack_hyperparams(configs)


def membership(configs: list[Config], names: list[str]) -> list[dict[str, Any]]:
    """Each run of a batch, in order: its name, seed and the values of the fields that
    vary in the batch (``run.files.write_batch``)."""
    first = configs[0]
    varying = [n for n in HYPER_FIELDS if any(getattr(c, n) != getattr(first, n) for c in configs)]
    return [{"name": name, "seed": c.seed, **{n: getattr(c, n) for n in varying}}
            for c, name in zip(configs, names, strict=True)]


def check_memory(config: Config, runs: int, obs_dim: int, act_dim: int,
                 available: int | None) -> None:
    """Refuses a batch that cannot fit in ``available`` bytes, naming the field to shrink
    (or the number of runs).

    Raises:
      ValueError: the total (``resources.memory_estimate``) is over 80% of ``available``.
    """
    found = over_budget(config, memory_parts(config, obs_dim, act_dim, runs, on_device=True), available)
    if not found:
        return
    field, shown, total = found
    raise ValueError(
        f"{field}={shown} is invalid for {runs} on-device runs: they would need about "
        f"{total / 2**30:.1f} GiB of memory (one replay buffer per run), "
        f"{available / 2**30:.1f} GiB are available; allowed: a smaller {field}, or fewer runs "
        "(--seeds, value lists)"
    )
