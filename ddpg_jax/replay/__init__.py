"""Array-based replay buffers: pure ``init / add / sample`` over fixed-shape pytrees.

``make_buffer(config)`` returns one ``Buffer`` interface for uniform and prioritized
replay, both with n-step returns computed at sample time (``replay.nstep``).

The names are imported on first use: ``config`` reads ``replay.base``'s checks, and
importing the buffers (and jax) there would slow every command's start.
"""

from ddpg_jax.lazy import lazy_exports

_EXPORTS = {
    "Batch": ".base",
    "Buffer": ".base",
    "BufferSample": ".base",
    "Transition": ".base",
    "make_buffer": ".buffer",
    "make_prioritized_buffer": ".prioritized",
    "make_uniform_buffer": ".uniform",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
