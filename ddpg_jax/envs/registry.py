"""The JAX environments, by the Gymnasium id each reproduces.

``JAX_ENVS`` maps an id to a factory ``make(dtype) -> JaxEnv``; ``register_jax_env`` adds
one (a test's probe environment, say). The extra evaluation metrics of an id are its JAX
environment's (``extra_metrics``), so the host loop's evaluation in Gymnasium and the
device loop's record the same ones, from one definition.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp

from ddpg_jax.envs import mjx_env
from ddpg_jax.envs.jax_env import JaxEnv, StepMetric
from ddpg_jax.envs.mountain_car_jax import make_mountain_car_env
from ddpg_jax.envs.pendulum_jax import EXTRA_METRICS as PENDULUM_METRICS
from ddpg_jax.envs.pendulum_jax import make_pendulum_env
from ddpg_jax.envs.pendulum_pixels_jax import ENV_ID as PENDULUM_PIXELS_ID
from ddpg_jax.envs.pendulum_pixels_jax import make_pendulum_pixels_env

JAX_ENVS: dict[str, Callable[[Any], JaxEnv]] = {
    "Pendulum-v1": make_pendulum_env,
    "MountainCarContinuous-v0": make_mountain_car_env,
    PENDULUM_PIXELS_ID: make_pendulum_pixels_env,  # --pixels (envs.pixels_id) of Pendulum-v1
    # MuJoCo's on MJX (the mjx extra; mjx_env imports it on first use)
    **{env_id: functools.partial(mjx_env.make_mjx_env, env_id) for env_id in mjx_env.TASKS},
}

_METRICS: dict[str, dict[str, StepMetric]] = {"Pendulum-v1": PENDULUM_METRICS}


def register_jax_env(env_id: str, make: Callable[[Any], JaxEnv]) -> None:
    """Makes ``make(dtype)`` the JAX environment of ``env_id`` (its spec's extra metrics
    become ``env_id``'s)."""
    JAX_ENVS[env_id] = make
    _METRICS[env_id] = dict(make(jnp.float32).spec.extra_metrics)


def check_jax_env(env_id: str) -> None:
    """Raises ``ValueError`` unless ``env_id`` has a JAX environment whose packages are
    installed (a missing extra: the message names the install command)."""
    if env_id not in JAX_ENVS:
        make_jax_env(env_id)  # raises, naming the ids that have one
    if env_id in mjx_env.TASKS:
        mjx_env.import_mjx(env_id)


def missing_install(env_id: str) -> str | None:
    """The command that installs what ``env_id``'s JAX environment needs, where it is not
    installed (None: nothing is missing)."""
    return None if env_id not in mjx_env.TASKS or mjx_env.mjx_installed() else mjx_env.INSTALL


def make_jax_env(env_id: str, dtype: Any = jnp.float32) -> JaxEnv:
    """The JAX environment of ``env_id``.

    Raises:
      ValueError: ``env_id`` has none, or one whose packages are not installed.
    """
    if env_id not in JAX_ENVS:
        raise ValueError(
            f"env_id={env_id!r} has no JAX environment for the on-device loop; allowed: "
            f"{', '.join(map(repr, JAX_ENVS))} (other environments train with the host loop, "
            "without --on-device)"
        )
    return JAX_ENVS[env_id](dtype)


def extra_metrics(env_id: str) -> dict[str, StepMetric]:
    """The extra evaluation metrics of ``env_id`` (none for most environments)."""
    return _METRICS.get(env_id, {})
