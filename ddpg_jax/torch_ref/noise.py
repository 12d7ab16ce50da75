"""Exploration noise, as the tutorial's ``OUNoise``, plus plain Gaussian noise.

The tutorial's ``OUNoise.sample()`` calls ``np.random.randn`` itself. Here the caller
hands in the standard normal ``eps``, so that a run can take its random numbers from
one source (its own ``torch.Generator``, or draws shared with the JAX implementation).
"""

from __future__ import annotations

import torch

from ddpg_jax.config import Config


class OUNoise:
    """Ornstein-Uhlenbeck noise, Euler steps of unit length, starting (and reset) at μ.

    ``x ← x + θ(μ - x) + σ ε`` per ``sample``.
    """

    def __init__(self, action_dim: int, mu: float = 0.0, theta: float = 0.15,
                 sigma: float = 0.2, dtype: torch.dtype = torch.float32):
        self.action_dim = action_dim
        self.mu = mu
        self.theta = theta
        self.sigma = sigma
        self.dtype = dtype
        self.reset()

    def reset(self) -> None:
        self.state = torch.full((self.action_dim,), self.mu, dtype=self.dtype)

    def sample(self, eps: torch.Tensor) -> torch.Tensor:
        """Advances the process by one step. ``eps: [action_dim]`` ~ N(0, 1)."""
        dx = self.theta * (self.mu - self.state)
        dx = dx + self.sigma * eps
        self.state = self.state + dx
        return self.state


class GaussianNoise:
    """Independent N(0, σ²) noise per step; ``reset`` does nothing."""

    def __init__(self, action_dim: int, sigma: float = 0.2, dtype: torch.dtype = torch.float32):
        self.action_dim = action_dim
        self.sigma = sigma
        self.dtype = dtype

    def reset(self) -> None:
        pass

    def sample(self, eps: torch.Tensor) -> torch.Tensor:
        """``eps: [action_dim]`` ~ N(0, 1)."""
        return self.sigma * eps


def make_noise(config: Config, action_dim: int, dtype: torch.dtype = torch.float32):
    """The noise that ``config.noise`` names, with the config's σ (and θ, μ)."""
    if config.noise == "ou":
        return OUNoise(action_dim, config.ou_mu, config.ou_theta, config.noise_scale, dtype)
    return GaussianNoise(action_dim, config.noise_scale, dtype)
