"""n-step returns, computed at sample time from stored one-step transitions.

For a sampled slot ``t`` the window is ``t, t+1, ..., t+m-1`` (ring order), where
``m <= n`` stops at the first step whose ``episode_end`` is set::

    reward   = Σ_{k<m} γ^k r_{t+k}
    next_obs = s'_{t+m-1}                    (the state after the window's last step)
    discount = γ^m (1 - terminated_{t+m-1})  (the multiplier of Q'(next_obs, μ'(next_obs)))

so a terminated episode does not bootstrap, a truncated one bootstraps from its last
next state, and nothing of the following episode enters the window.

The windows are assembled at sample time from plain one-step items (why, rather than an
accumulator that writes n-step items: ``experiments/per_nstep/README.md``).

The newest items: a window that is not complete yet (fewer than ``n`` steps written
from it, and no episode end among them) would bootstrap from whatever happens to be at
the write head. Such items are *not ready*: at most the ``n - 1`` newest, they are left
out of sampling (the uniform buffer draws only among the ready ones; the prioritized
one gives them priority 0 until they become ready, then the maximum priority), so
every sampled target is the full n-step target or one cut by the episode's end.
``assemble`` still cuts windows at the head, so no slot that was never written, or
that holds the oldest data the ring is about to overwrite, can enter a window.

Demonstrations: with ``demo_size = D > 0`` slots ``0 .. D-1`` hold demonstration items
(``ring.load``) and the agent's items cycle over ``D .. capacity - 1`` (``agent_slot``).
A window that starts in the demos stays in them (it is cut at slot ``D - 1``, as at an
episode end but bootstrapping there, with ``γ^m``); one that starts in the agent's part
stays in that part. Demo items are always ready. ``D = 0`` is the plain ring, the same
program as without demos.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from ddpg_jax.replay.base import Batch, Transition
from ddpg_jax.replay.ring import RingState
from ddpg_jax.replay_settings import discount_powers  # noqa: F401 (nstep.discount_powers)


def agent_slot(x: jax.Array, capacity: int, demo_size: int = 0) -> jax.Array:
    """``x`` (a slot position, any int) wrapped onto the agent's part of the ring,
    ``[demo_size, capacity)``; ``x % capacity`` without demos."""
    if demo_size == 0:
        return x % capacity
    return demo_size + (x - demo_size) % (capacity - demo_size)


def num_incomplete(data: Transition, insert_pos: jax.Array, size: jax.Array, n_step: int,
                   demo_size: int = 0):
    """How many of the newest items are not ready: ``[]`` int32, in ``[0, n - 1]``.

    Item ``h - k`` (``h`` the write position, ``k = 1 .. n-1``) has ``k`` steps written
    from it; it is not ready while none of them ends the episode.
    """
    if n_step == 1:
        return jnp.zeros((), jnp.int32)
    capacity = data.reward.shape[0]
    back = jnp.arange(1, n_step)
    ends = data.episode_end[agent_slot(insert_pos - back, capacity, demo_size)] > 0
    open_since = jnp.cumprod(~ends) > 0  # no episode end among items h-k .. h-1
    return jnp.sum(open_since & (back <= size - demo_size)).astype(jnp.int32)


def num_ready(state: RingState, n_step: int, demo_size: int = 0) -> jax.Array:
    """Items that may be sampled: ``size`` minus the not-ready newest ones, ``[]``."""
    return state.size - num_incomplete(state.data, state.insert_pos, state.size, n_step, demo_size)


def ready_slots(state: RingState, ranks: jax.Array, n_step: int, demo_size: int = 0) -> jax.Array:
    """Maps ``ranks: [B]`` in ``[0, num_ready)`` to slots, oldest item first.

    The ready items are the oldest ``num_ready`` in ring order (the demos first). For
    ``n = 1`` every item is ready and the rank is the slot itself (the one-step buffer's
    draw, unchanged; the filled slots are ``0 .. size - 1``, demos or not).
    """
    if n_step == 1:
        return ranks
    capacity = state.data.reward.shape[0]
    if demo_size == 0:
        oldest = (state.insert_pos - state.size) % capacity
        return (oldest + ranks) % capacity
    oldest = agent_slot(state.insert_pos - (state.size - demo_size), capacity, demo_size)
    return jnp.where(ranks < demo_size, ranks,
                     agent_slot(oldest + ranks - demo_size, capacity, demo_size))


def newly_ready(data: Transition, insert_pos: jax.Array, size: jax.Array, n_step: int,
                demo_size: int = 0):
    """After an add at ``insert_pos``: which of the ``n`` newest slots just became ready.

    Args:
      data: the stored items, after the add.
      insert_pos: where the add wrote (the position before the add).
      size: the fill level after the add.
      n_step: n.

    Returns:
      ``(slots: [n], became: [n] bool)``; ``slots[k]`` is the item ``k`` steps older
      than the new one (``slots[0]`` the new one). Item ``k`` is ready once ``k + 1 >= n``
      steps are written from it or one of its ``k + 1`` steps ends the episode; it
      became ready now if it was not before this add (the new item never was).
    """
    capacity = data.reward.shape[0]
    back = jnp.arange(n_step)
    slots = agent_slot(insert_pos - back, capacity, demo_size)
    if n_step == 1:
        return slots, jnp.ones((1,), bool)
    ends = (data.episode_end[slots] > 0).astype(jnp.int32)
    ends_through = jnp.cumsum(ends)  # episode ends among items h-k .. h
    ready_now = (back == n_step - 1) | (ends_through > 0)
    ready_before = (back >= 1) & (ends_through - ends[0] > 0)
    exists = back < size - demo_size  # the agent's items only
    return slots, exists & ready_now & ~ready_before


def assemble(
    data: Transition,
    slots: jax.Array,
    insert_pos: jax.Array,
    size: jax.Array,
    n_step: int,
    powers: Any,
    demo_size: int = 0,
) -> Batch:
    """The n-step transitions that start at ``slots``.

    Args:
      data: the stored one-step items (leaves ``[capacity, ...]``; ``episode_end``
        required for ``n > 1``).
      slots: ``[B]`` int, start slots (ready items).
      insert_pos: ``[]`` the ring's write position.
      size: ``[]`` the ring's fill level.
      n_step: n >= 1 (static).
      powers: ``[n + 1]``, ``γ^0 .. γ^n`` (``discount_powers``; an array leaf of
        ``Hyperparams`` in the train step).
      demo_size: D, the demonstration slots at the front (static; 0: none).

    Returns:
      A ``Batch`` with leaves ``[B, ...]``. For ``n = 1`` it is the stored transition
      with ``discount = γ (1 - terminated)``, bit for bit.
    """
    powers = jnp.asarray(powers, data.reward.dtype)
    obs = data.obs[slots]
    action = data.action[slots]
    if n_step == 1:
        return Batch(
            obs=obs,
            action=action,
            reward=data.reward[slots],
            next_obs=data.next_obs[slots],
            discount=powers[1] * (1.0 - data.terminated[slots]),
        )
    capacity = data.reward.shape[0]
    offsets = jnp.arange(n_step)
    if demo_size == 0:
        window = (slots[:, None] + offsets) % capacity  # [B, n]
        # Written items from the slot up to the newest, inclusive (a full ring: all of it).
        limit = jnp.minimum((insert_pos - slots - 1) % capacity + 1, size)
    else:
        window, limit = _partitioned_window(slots, offsets, insert_pos, size, capacity, demo_size)
    ends = (data.episode_end[window] > 0).astype(jnp.int32)
    ended_before = jnp.cumsum(ends, axis=1) - ends > 0  # an episode end earlier in the window
    inside = ~ended_before & (offsets < limit[:, None])
    steps = jnp.sum(inside, axis=1).astype(jnp.int32)
    rewards = jnp.where(inside, powers[:n_step] * data.reward[window], 0.0)
    if demo_size == 0:
        last = (slots + steps - 1) % capacity
    else:
        last = jnp.take_along_axis(window, (steps - 1)[:, None], axis=1)[:, 0]
    return Batch(
        obs=obs,
        action=action,
        reward=jnp.sum(rewards, axis=1),
        next_obs=data.next_obs[last],
        discount=powers[steps] * (1.0 - data.terminated[last]),
    )


def _partitioned_window(slots, offsets, insert_pos, size, capacity: int, demo_size: int):
    """The window slots ``[B, n]`` and how many of them may be used ``[B]``, with demos:
    a demo window runs up to slot ``D - 1``, an agent window around the agent's part up
    to its newest item."""
    is_demo = slots < demo_size
    ahead = slots[:, None] + offsets
    window = jnp.where(is_demo[:, None], jnp.minimum(ahead, demo_size - 1),
                       agent_slot(ahead, capacity, demo_size))
    agent_items = size - demo_size
    written = (insert_pos - slots - 1) % (capacity - demo_size) + 1
    limit = jnp.where(is_demo, demo_size - slots, jnp.minimum(written, agent_items))
    return window, limit
