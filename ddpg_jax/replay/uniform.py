"""Uniform replay with n-step returns.

The buffer stores one-step ``Transition`` items in a ring buffer (``replay.ring``) and
draws uniformly among the ready ones (``replay.nstep``); ``sample`` returns n-step
``Batch`` es with unit importance weights. Its state is the ``RingState`` itself. With
``demo_size > 0`` the first slots hold demonstrations (``load_demos``), drawn uniformly
with the rest and never overwritten.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddpg_jax.replay import nstep
from ddpg_jax.replay.base import Buffer, BufferSample, check_demo_size, check_n_step
from ddpg_jax.replay.ring import RingState, make_ring_buffer


def make_uniform_buffer(capacity: int, n_step: int = 1, gamma: float = 0.99,
                        demo_size: int = 0) -> Buffer:
    """Uniform replay over the ready items, with n-step returns.

    Args:
      capacity: number of one-step transitions kept (demonstrations included).
      n_step: n of the n-step returns (1: one-step transitions).
      gamma: γ of the returns and of the bootstrap multiplier.
      demo_size: slots kept for demonstrations (``load_demos``, before any ``add``).

    Raises:
      ValueError: on a capacity < 1, an n_step outside ``[1, capacity]``, or a
        demo_size that leaves fewer than n_step slots for the agent.
    """
    make_ring_buffer(capacity)  # the capacity's check comes first
    check_n_step(n_step, capacity)
    check_demo_size(demo_size, capacity, n_step)
    ring = make_ring_buffer(capacity, demo_size)
    default_powers = nstep.discount_powers(gamma, n_step)

    def add(state: RingState, item, hyper=None) -> RingState:
        del hyper  # nothing to weigh
        return ring.add(state, item)

    def sample(key: jax.Array, state: RingState, batch_size: int, step=0, hyper=None) -> BufferSample:
        del step  # no schedule in uniform sampling
        powers = default_powers if hyper is None else hyper.gamma_powers
        ready = nstep.num_ready(state, n_step, demo_size)
        # The draw is int64 under jax_enable_x64 (the float64 parity runs); slots are int32.
        ranks = jax.random.randint(key, (batch_size,), 0, jnp.maximum(ready, 1)).astype(jnp.int32)
        slots = nstep.ready_slots(state, ranks, n_step, demo_size)
        experience = nstep.assemble(state.data, slots, state.insert_pos, state.size, n_step, powers,
                                    demo_size)
        weights = jnp.ones((batch_size,), experience.reward.dtype)
        return BufferSample(experience, slots, weights)

    def load_demos(state: RingState, items, hyper=None) -> RingState:
        del hyper  # nothing to weigh
        return ring.load(state, items)

    def num_ready(state: RingState) -> jax.Array:
        return nstep.num_ready(state, n_step, demo_size)

    def can_sample(state: RingState, min_size: int) -> jax.Array:
        return num_ready(state) >= min_size

    return Buffer(
        init=ring.init,
        add=add,
        sample=sample,
        can_sample=can_sample,
        num_ready=num_ready,
        capacity=capacity,
        n_step=n_step,
        demo_size=demo_size,
        load_demos=load_demos if demo_size else None,
    )
