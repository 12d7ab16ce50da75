"""The PyTorch 2 reference: the original tutorial's DDPG, written plainly.

The tutorial's design (``Actor``, ``Critic``, ``ReplayBuffer`` and its prioritized and
n-step upgrades, ``OUNoise``, ``DDPG`` with ``update()``, and a training loop) driven by
the same ``Config`` and the same semantics switches as the JAX package, so that the two
can be compared number for number (``ddpg_jax.parity``). It is a reference, not a fast
path: imperative, one object per idea, every step visible.

Only ``config`` and the environment helpers (``envs``: construction, action scaling,
the step protocol) are imported from the package here; ``torch_ref.convert`` (weights
and Adam states both ways) also knows the JAX agent's state layout. Importing this package
without torch raises ``ImportError`` naming the install command; nothing else in
``ddpg_jax`` imports it at module level.
"""

try:
    import torch
except ImportError as e:  # pragma: no cover - exercised only where torch is missing
    raise ImportError(
        "ddpg_jax.torch_ref needs PyTorch >= 2.0; install the CPU build with "
        "`pip install torch==2.13.0`"
    ) from e

if int(torch.__version__.split(".")[0]) < 2:  # pragma: no cover
    raise ImportError(f"ddpg_jax.torch_ref needs PyTorch >= 2.0, found {torch.__version__}")

from ddpg_jax.torch_ref.ddpg import DDPG  # noqa: E402
from ddpg_jax.torch_ref.networks import Actor, Critic  # noqa: E402
from ddpg_jax.torch_ref.noise import GaussianNoise, OUNoise, make_noise  # noqa: E402
from ddpg_jax.torch_ref.replay import (  # noqa: E402
    Batch,
    NStepReplayBuffer,
    PrioritizedReplayBuffer,
    ReplayBuffer,
    make_replay_buffer,
)
from ddpg_jax.torch_ref.train import (  # noqa: E402
    Draws,
    TorchDraws,
    TrainResult,
    benchmark_steps_per_second,
    train,
)

__all__ = [
    "DDPG", "Actor", "Batch", "Critic", "Draws", "GaussianNoise", "NStepReplayBuffer", "OUNoise",
    "PrioritizedReplayBuffer", "ReplayBuffer", "TorchDraws", "TrainResult",
    "benchmark_steps_per_second", "make_noise", "make_replay_buffer", "train",
]
