"""ddpg_jax: DDPG (Lillicrap et al., 2015) as pure JAX functions."""

from ddpg_jax.config import Config

__all__ = ["Config"]
__version__ = "0.1.0"
