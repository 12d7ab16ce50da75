"""The replay interface shared by the uniform and the prioritized buffer, and the uniform one.

``Buffer(init, add, sample, set_priorities, can_sample, num_ready)`` is what the train
step sees; ``replay.buffer.make_buffer(config)`` picks the kind. Both kinds store
one-step ``Transition`` items in a ``RingBuffer`` and return n-step transitions
(``replay.nstep``) from ``sample``. For the uniform buffer the state is the
``RingState`` itself and ``set_priorities`` returns it unchanged.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.replay import nstep
from ddpg_jax.replay.ring import BufferSample, RingState, make_ring_buffer


class Buffer(NamedTuple):
    """Pure replay functions; none is jitted (the caller jits and donates the state).

    - ``init(example) -> state``: ``example`` is one ``Transition`` (no batch axis).
    - ``add(state, item) -> state``: writes one transition.
    - ``sample(key, state, batch_size, step=0) -> BufferSample``: ``experience`` is an
      ``NStepTransition`` batch, ``indices [B]`` its start slots, ``weights [B]`` the
      importance weights (ones for uniform). ``step`` is the number of updates done so
      far; it drives the prioritized buffer's β schedule. Call only when
      ``can_sample(state, 1)``.
    - ``set_priorities(state, indices, priorities) -> state``: ``priorities [B] >= 0``
      for the slots ``indices [B]`` of the last sample; indices outside
      ``[0, capacity)`` are skipped, which masks entries without a branch (a no-op for
      uniform).
    - ``can_sample(state, min_size) -> bool []``: at least ``min_size`` ready items.
    - ``num_ready(state) -> int32 []``: items that can be sampled.
    """

    init: Any
    add: Any
    sample: Any
    set_priorities: Any
    can_sample: Any
    num_ready: Any
    capacity: int
    n_step: int
    prioritized: bool


def check_n_step(capacity: int, n_step: int) -> None:
    """Raises ``ValueError`` unless ``1 <= n_step <= capacity``."""
    if not isinstance(n_step, int) or isinstance(n_step, bool) or n_step < 1:
        raise ValueError(f"n_step={n_step!r} is invalid; allowed: an integer >= 1")
    if n_step > capacity:
        raise ValueError(
            f"n_step={n_step!r} is larger than the capacity {capacity!r}; allowed: n_step <= capacity"
        )


def make_uniform_buffer(capacity: int, n_step: int = 1, gamma: float = 0.99) -> Buffer:
    """Uniform replay over the ready items, with n-step returns.

    Args:
      capacity: number of one-step transitions kept.
      n_step: n of the n-step returns (1: one-step transitions).
      gamma: γ of the returns and of the bootstrap multiplier.

    Raises:
      ValueError: on a capacity < 1 or an n_step outside ``[1, capacity]``.
    """
    ring = make_ring_buffer(capacity)
    check_n_step(capacity, n_step)

    def sample(key: jax.Array, state: RingState, batch_size: int, step=0) -> BufferSample:
        del step  # no schedule in uniform sampling
        ready = nstep.num_ready(state, n_step)
        # The ring buffer's own draw (int64 under jax_enable_x64), then int32 slots.
        ranks = jax.random.randint(key, (batch_size,), 0, jnp.maximum(ready, 1)).astype(jnp.int32)
        slots = nstep.ready_slots(state, ranks, n_step)
        experience = nstep.assemble(
            state.data, slots, state.insert_pos, state.size, n_step, gamma
        )
        weights = jnp.ones((batch_size,), experience.reward.dtype)
        return BufferSample(experience, slots, weights)

    def set_priorities(state: RingState, indices: jax.Array, priorities: jax.Array) -> RingState:
        del indices, priorities
        return state

    def num_ready(state: RingState) -> jax.Array:
        return nstep.num_ready(state, n_step)

    def can_sample(state: RingState, min_size: int) -> jax.Array:
        return num_ready(state) >= min_size

    return Buffer(
        init=ring.init,
        add=ring.add,
        sample=sample,
        set_priorities=set_priorities,
        can_sample=can_sample,
        num_ready=num_ready,
        capacity=capacity,
        n_step=n_step,
        prioritized=False,
    )
