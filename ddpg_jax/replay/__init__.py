"""Array-based replay buffers: pure ``init / add / sample`` over fixed-shape pytrees."""

from ddpg_jax.replay.ring import BufferSample, RingBuffer, RingState, Transition, make_ring_buffer

__all__ = ["BufferSample", "RingBuffer", "RingState", "Transition", "make_ring_buffer"]
