"""Exploration noise as pure functions with explicit keys.

Both kinds share one interface, ``init() -> state``, ``reset(state) -> state`` and
``sample(key, state, hyper=None) -> (noise, new_state)``, so the train step treats them
alike. ``hyper`` carries σ and θ as arrays (``Hyperparams``; None: the values the
process was built with), so a vmapped run can explore with its own scale.
Unlike rlax's OU helper, ``sample`` returns the advanced state: the process is carried
by the caller, and nothing is lost between calls.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp

if TYPE_CHECKING:  # annotations only: noise sits on the floor of config and hyperparams
    from ddpg_jax.config import Config
    from ddpg_jax.hyperparams import Hyperparams


class Noise(NamedTuple):
    """A noise process: ``init() -> state``, ``reset(state) -> state``,
    ``sample(key, state, hyper=None) -> (noise: [act_dim], state)``."""

    init: Any
    reset: Any
    sample: Any


def ornstein_uhlenbeck(act_dim: int, theta: float, sigma: float, mu: float = 0.0) -> Noise:
    """Euler-discretised OU process with unit time step, as the tutorial's ``OUNoise``.

    ``x_{t+1} = x_t + θ(μ - x_t) + σ ε_t``, ``ε_t ~ N(0, I)``, starting (and reset) at μ.
    Its stationary variance is ``σ² / (θ (2 - θ))``.

    Args:
      act_dim: size of the action.
      theta: mean-reversion rate θ in [0, 2].
      sigma: scale σ of the increments.
      mu: long-run mean μ.
    """

    def init(dtype=jnp.float32):
        return jnp.full((act_dim,), mu, dtype)

    def reset(state):
        return jnp.full_like(state, mu)

    def sample(key, state, hyper: Hyperparams | None = None):
        th, sd = (theta, sigma) if hyper is None else (hyper.ou_theta, hyper.noise_scale)
        eps = jax.random.normal(key, state.shape, state.dtype)
        new_state = state + th * (mu - state) + sd * eps
        return new_state, new_state

    return Noise(init, reset, sample)


def gaussian(act_dim: int, sigma: float) -> Noise:
    """Independent N(0, σ²) noise per step; its state is unused (kept for the interface)."""

    def init(dtype=jnp.float32):
        return jnp.zeros((act_dim,), dtype)

    def reset(state):
        return state

    def sample(key, state, hyper: Hyperparams | None = None):
        sd = sigma if hyper is None else hyper.noise_scale
        return sd * jax.random.normal(key, state.shape, state.dtype), state

    return Noise(init, reset, sample)


def make_noise(config: Config, act_dim: int) -> Noise:
    """The noise process that ``config.noise`` names."""
    if config.noise == "ou":
        return ornstein_uhlenbeck(act_dim, config.ou_theta, config.noise_scale, config.ou_mu)
    return gaussian(act_dim, config.noise_scale)
