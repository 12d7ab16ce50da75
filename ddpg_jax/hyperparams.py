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
from typing import Any, NamedTuple

import numpy as np

from ddpg_jax.config import Config
from ddpg_jax.replay.nstep import discount_powers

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


def stack_hyperparams(configs: Sequence[Config], dtype: Any = np.float32) -> Hyperparams:
    """The hyperparameters of ``configs`` stacked on a leading runs axis, for ``jax.vmap``.

    Raises:
      ValueError: the configs differ in a field that is not a float hyperparameter
        (one compiled call needs one structure).
    """
    if not configs:
        raise ValueError("configs is empty; allowed: one config or more")
    first = configs[0].to_dict()
    for other in configs[1:]:
        for name, value in other.to_dict().items():
            if name not in FLOAT_FIELDS and name != "seed" and value != first[name]:
                raise ValueError(
                    f"{name}={value!r} differs from {first[name]!r} across the runs; allowed: "
                    f"runs that differ only in {', '.join(FLOAT_FIELDS)} (and seed)")
    each = [hyperparams_of(c, dtype) for c in configs]
    return Hyperparams(*(np.stack(leaves) for leaves in zip(*each, strict=True)))
