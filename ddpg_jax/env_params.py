"""The conditions an environment can be evaluated or trained under, and their bounds.

Imports nothing of the package, so that ``config`` (which validates ``randomize``) and
``envs`` (which applies the values) read one table.

- Physical parameters, per environment (``PHYSICAL``): for ``Pendulum-v1`` the mass, the
  length, the gravity and the motor's torque limit of Gymnasium's ``PendulumEnv``
  (``m``, ``l``, ``g``, ``max_torque``), each > 0. A torque limit below the nominal 2
  saturates the motor: the policy's action is still scaled to ±2, and the environment
  clips it at ``max_torque``, as Gymnasium's step does.
- Perturbations every environment has (``PERTURBATIONS``): ``obs_noise`` (σ of Gaussian
  noise added to each observation the policy sees), ``action_noise`` (σ of Gaussian noise
  on the policy's [-1, 1] action, clipped back to [-1, 1]) and ``latency`` (the action
  is applied ``latency`` steps late; before that the environment gets the midpoint of its
  action bounds, zero torque for Pendulum).
"""

from __future__ import annotations

import math

PHYSICAL: dict[str, dict[str, float]] = {
    "Pendulum-v1": {"mass": 1.0, "length": 1.0, "gravity": 10.0, "max_torque": 2.0},
}
PERTURBATIONS: dict[str, float] = {"obs_noise": 0.0, "action_noise": 0.0, "latency": 0}
MAX_LATENCY = 100  # steps; the latency queue is this long at most


def physical(env_id: str) -> dict[str, float]:
    """The nominal physical parameters of ``env_id`` (empty where it has none)."""
    return dict(PHYSICAL.get(env_id, {}))


def axes(env_id: str) -> dict[str, float]:
    """Every condition of ``env_id`` with its nominal value: the perturbations, then the
    physical parameters."""
    return {**PERTURBATIONS, **physical(env_id)}


def check_value(env_id: str, name: str, value: float, field: str) -> None:
    """Raises a one-line ``ValueError`` unless ``name = value`` is a condition of
    ``env_id`` within its bounds; ``field`` names where the value came from."""
    allowed_names = axes(env_id)
    if name not in allowed_names:
        raise ValueError(f"{field}: {name!r} is not a condition of {env_id}; allowed: "
                         f"{', '.join(allowed_names)}")
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{field}: {name}={value!r} is invalid; allowed: a finite number")
    if name == "latency":
        if value != int(value) or not 0 <= value <= MAX_LATENCY:
            raise ValueError(f"{field}: latency={value!r} is invalid; allowed: an integer "
                             f"number of steps in [0, {MAX_LATENCY}]")
    elif name in PERTURBATIONS:
        if value < 0:
            raise ValueError(f"{field}: {name}={value!r} is invalid; allowed: a number >= 0")
    elif value <= 0:
        raise ValueError(f"{field}: {name}={value!r} is invalid; allowed: a number > 0 "
                         f"({env_id}'s nominal {name} is {allowed_names[name]})")


def parse_ranges(text: str, env_id: str, field: str = "randomize") -> dict[str, tuple[float, float]]:
    """``"mass=0.7:1.3,length=0.8:1.2"`` -> ``{"mass": (0.7, 1.3), "length": (0.8, 1.2)}``.

    Each name is a physical parameter of ``env_id``, given once, with ``0 < low <= high``;
    an empty text is no randomization.

    Raises:
      ValueError: one line naming ``field``, the item and what is allowed.
    """
    if not text:
        return {}
    names = physical(env_id)
    if not names:
        raise ValueError(f"{field}={text!r} is invalid for env_id={env_id!r}, which has no "
                         f"physical parameters; allowed: '' (or an env_id of {', '.join(PHYSICAL)})")
    example = "allowed: NAME=LOW:HIGH[,NAME=LOW:HIGH...], e.g. mass=0.7:1.3,length=0.8:1.2"
    out: dict[str, tuple[float, float]] = {}
    for item in text.split(","):
        name, eq, bounds = item.strip().partition("=")
        low, colon, high = bounds.partition(":")
        if not (eq and colon):
            raise ValueError(f"{field}: {item!r} is invalid; {example}")
        if name not in names:
            raise ValueError(f"{field}: {name!r} is not a physical parameter of {env_id}; "
                             f"allowed: {', '.join(names)}")
        if name in out:
            raise ValueError(f"{field}: {name!r} is given twice; {example}")
        try:
            lo, hi = float(low), float(high)
        except ValueError:
            raise ValueError(f"{field}: {item!r} is invalid; {example}") from None
        for value in (lo, hi):
            check_value(env_id, name, value, field)
        if lo > hi:
            raise ValueError(f"{field}: {item!r} has LOW > HIGH; allowed: LOW <= HIGH")
        out[name] = (lo, hi)
    return out
