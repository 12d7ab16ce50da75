"""The float hyperparameters of a run as a pytree of arrays, carried in the train state.

Structural settings (network sizes, batch size, buffer kind and capacity, n) fix shapes
and stay in ``Config``, static. The float ones are leaves of ``Hyperparams``, so a jitted
train step reads them as data: ``jax.vmap`` over a stacked ``Hyperparams`` trains several
settings in one compiled call, without a retrace per value.

A few leaves are derived from the others on the host, in double precision, exactly as
the code computed them when they were Python constants (``1 - τ``, ``1 - β0``,
``γ^0 .. γ^n``): a value given as an array gives the same numbers as that value in the
config. Build them with ``hyperparams_of`` (one config) or ``stack_hyperparams`` (many),
never field by field.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from ddpg_jax.replay_settings import discount_powers

if TYPE_CHECKING:  # annotations only: hyperparams sits on the floor of config
    from ddpg_jax.config import Config

# The config fields that are leaves, in the order of Hyperparams' leading fields.
FLOAT_FIELDS = ("actor_lr", "critic_lr", "tau", "gamma", "noise_scale", "ou_theta",
                "per_alpha", "per_beta0")


class Hyperparams(NamedTuple):
    """Scalars (``[]``, or ``[R]`` stacked over R runs), except ``gamma_powers``
    (``[n + 1]``, or ``[R, n + 1]``)."""

    actor_lr: Any
    critic_lr: Any
    tau: Any
    gamma: Any
    noise_scale: Any
    ou_theta: Any
    per_alpha: Any
    per_beta0: Any
    tau_complement: Any  # 1 - τ, the Polyak weight of the old target
    beta0_complement: Any  # 1 - β0, the span of PER's β schedule
    gamma_powers: Any  # γ^0, γ^1, ..., γ^n of the n-step returns


def hyperparams_of(config: Config, dtype: Any = np.float32) -> Hyperparams:
    """The config's float hyperparameters as numpy arrays of ``dtype``."""
    cast = lambda x: np.asarray(x, np.float64).astype(dtype)  # noqa: E731
    values = [cast(getattr(config, name)) for name in FLOAT_FIELDS]
    return Hyperparams(*values, tau_complement=cast(1.0 - config.tau),
                       beta0_complement=cast(1.0 - config.per_beta0),
                       gamma_powers=cast(discount_powers(config.gamma, config.n_step)))


def structure_of(config: Config) -> dict[str, Any]:
    """The fields that fix a compiled call's structure: every field but the seed and the
    float hyperparameters (``FLOAT_FIELDS``), as in ``config.to_dict()``."""
    return {k: v for k, v in config.to_dict().items() if k not in ("seed", *FLOAT_FIELDS)}


def check_same_structure(configs: Sequence[Config]) -> Config:
    """The first of ``configs``, once every other one has its structure (``structure_of``):
    runs that one compiled call can train together.

    Raises:
      ValueError: ``configs`` is empty, or a structural field differs, naming the field,
        both values and the fields allowed to differ.
    """
    if not configs:
        raise ValueError("configs is empty; allowed: one config or more")
    first = structure_of(configs[0])
    for other in configs[1:]:
        for name, value in structure_of(other).items():
            if value != first[name]:
                raise ValueError(
                    f"{name}={value!r} differs from {first[name]!r} across the runs; allowed to "
                    f"differ in one compiled call: seed, {', '.join(FLOAT_FIELDS)}")
    return configs[0]


def stack_hyperparams(configs: Sequence[Config], dtype: Any = np.float32) -> Hyperparams:
    """The hyperparameters of ``configs`` stacked on a leading runs axis, for ``jax.vmap``.

    Raises:
      ValueError: as ``check_same_structure`` (one compiled call needs one structure).
    """
    check_same_structure(configs)
    each = [hyperparams_of(c, dtype) for c in configs]
    return Hyperparams(*(np.stack(leaves) for leaves in zip(*each, strict=True)))
