"""Array-based replay buffers: pure ``init / add / sample`` over fixed-shape pytrees.

``make_buffer(config)`` returns one ``Buffer`` interface for uniform and prioritized
replay, both with n-step returns computed at sample time (``nstep``).
"""

from ddpg_jax.replay.buffer import make_buffer
from ddpg_jax.replay.nstep import NStepTransition
from ddpg_jax.replay.prioritized import PrioritizedState, make_prioritized_buffer
from ddpg_jax.replay.ring import BufferSample, RingBuffer, RingState, Transition, make_ring_buffer
from ddpg_jax.replay.sum_tree import SumTree, make_sum_tree
from ddpg_jax.replay.uniform import Buffer, make_uniform_buffer

__all__ = [
    "Buffer",
    "BufferSample",
    "NStepTransition",
    "PrioritizedState",
    "RingBuffer",
    "RingState",
    "SumTree",
    "Transition",
    "make_buffer",
    "make_prioritized_buffer",
    "make_ring_buffer",
    "make_sum_tree",
    "make_uniform_buffer",
]
