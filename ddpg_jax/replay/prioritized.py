"""Prioritized experience replay (Schaul et al., 2016, arXiv:1511.05952), proportional variant.

Item ``i`` is drawn with probability ``P(i) = p_i^α / Σ_k p_k^α``; the sum tree stores
``p_i^α`` per slot. A batch of B is drawn stratified: target ``b`` is uniform in the
``b``-th of B equal parts of ``[0, Σ p^α)``, which keeps each draw's marginal at
``P(i)`` and spreads a batch over the whole buffer. The importance weights are

    w_i = (N · P(i))^-β / max_j w_j,    β = β0 + (1 - β0) · min(1, step / beta_steps)

with ``N`` the number of stored items, ``j`` over the sampled batch, and ``step`` the
number of updates done before this sample (``AgentState.step``: β corrects the bias of
the updates, so it follows their count, whatever ``learning_starts`` or the warm-up).
Weights are normalised by the batch's largest weight, as the original tutorial and
Dopamine do (``N`` cancels), not by the buffer-wide maximum of the paper's Algorithm 1
(why: ``experiments/per_nstep/README.md``).

New items enter at ``max_priority^α``, the largest priority set so far (1 at the
start), so each is likely to be replayed soon after it arrives. The train step sets
``p_i = |δ_i| + ε`` from the update's TD errors. A priority of 0 (at any α, 0^0
included) makes an item impossible to draw; the n-step windows use this for the
newest items that are not ready yet (see ``replay.nstep``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ddpg_jax.replay import nstep
from ddpg_jax.replay.base import Buffer, BufferSample, check_demo_size, check_n_step, check_per
from ddpg_jax.replay.ring import RingState, make_ring_buffer
from ddpg_jax.replay.sum_tree import make_sum_tree


class PrioritizedState(NamedTuple):
    """The stored items, the sum tree of ``p^α`` over their slots (0: never drawn) and
    the largest priority set so far (``[]``); both in the buffer's priority dtype."""

    ring: RingState
    tree: jax.Array
    max_priority: jax.Array


def beta_at(step: jax.Array, beta0_complement: Any, beta_steps: int, dtype=jnp.float32) -> jax.Array:
    """β after ``step`` updates: linear from β0 at step 0 to exactly 1 at ``beta_steps``,
    computed in ``dtype`` as ``1 - (1 - β0) · max(1 - step / beta_steps, 0)``; the caller
    gives ``1 - β0``."""
    left = jnp.maximum(1.0 - jnp.asarray(step, dtype) / beta_steps, 0.0)
    return 1.0 - beta0_complement * left


def beta_schedule(beta0: float, beta_steps: int, dtype=jnp.float32):
    """``step -> β`` for a fixed β0 (see ``beta_at``)."""
    return lambda step: beta_at(step, 1.0 - beta0, beta_steps, dtype)


def stratified_uniforms(key: jax.Array, batch_size: int, dtype=jnp.float32) -> jax.Array:
    """The ``[batch_size]`` U[0, 1) draws behind one stratified sample: draw ``b`` picks
    the target ``(b + u_b) · total / batch_size``. ``sample`` draws exactly these from its
    key (the torch reference's parity replays them)."""
    return jax.random.uniform(key, (batch_size,), dtype)


def make_prioritized_buffer(
    capacity: int,
    n_step: int = 1,
    gamma: float = 0.99,
    alpha: float = 0.6,
    beta0: float = 0.4,
    beta_steps: int = 20_000,
    fanout: int = 16,
    dtype=jnp.float32,
    demo_size: int = 0,
) -> Buffer:
    """Proportional prioritized replay with n-step returns.

    Args:
      capacity: number of one-step transitions kept.
      n_step: n of the n-step returns.
      gamma: γ of the returns.
      alpha: α, how strongly priorities skew sampling (0: uniform).
      beta0: β at step 0.
      beta_steps: updates over which β rises linearly to 1.
      fanout: children per sum-tree node.
      dtype: float dtype of the priorities, the sum tree, β and the draws (float32;
        float64 under ``jax_enable_x64`` for the parity checks).
      demo_size: slots kept for demonstrations (``load_demos``, before any ``add``); they
        enter at the maximum priority and are drawn by priority with the rest.

    Raises:
      ValueError: naming the first invalid argument.
    """
    make_ring_buffer(capacity)  # the capacity's check comes first
    check_n_step(n_step, capacity)
    check_demo_size(demo_size, capacity, n_step)
    ring = make_ring_buffer(capacity, demo_size)
    check_per(alpha, beta0, beta_steps)  # the α bound needs per_eps: Config checks it
    tree_fns = make_sum_tree(capacity, fanout, dtype)
    # The float settings when no Hyperparams are given (a train step passes its own).
    defaults = {"per_alpha": alpha, "beta0_complement": 1.0 - beta0,
                "gamma_powers": nstep.discount_powers(gamma, n_step)}

    def setting(hyper, name: str):
        return defaults[name] if hyper is None else getattr(hyper, name)

    # p^α overflows float32 for large priorities and α (1e6^10); capped leaves keep the
    # total finite, so sampling stays defined (such items become equally likely).
    leaf_cap = float(jnp.finfo(dtype).max) / (2 * capacity)

    def leaf_values(priorities: jax.Array, alpha) -> jax.Array:
        p = jnp.asarray(priorities, dtype)
        powered = jnp.minimum(jnp.power(jnp.where(p > 0, p, 1.0), alpha), leaf_cap)
        return jnp.where(p > 0, powered, 0.0)

    def init(example) -> PrioritizedState:
        return PrioritizedState(ring.init(example), tree_fns.init(), jnp.ones((), dtype))

    def add(state: PrioritizedState, item, hyper=None) -> PrioritizedState:
        """Writes ``item``; it (and any older item its arrival completes) gets the maximum
        priority once ready. The slot's old priority is dropped with the old item."""
        pos = state.ring.insert_pos
        ring_state = ring.add(state.ring, item)
        slots, became = nstep.newly_ready(ring_state.data, pos, ring_state.size, n_step, demo_size)
        current = tree_fns.get(state.tree, slots)
        fresh = leaf_values(state.max_priority, setting(hyper, "per_alpha"))
        is_new = jnp.arange(n_step) == 0
        values = jnp.where(became, fresh, jnp.where(is_new, 0.0, current))
        return state._replace(ring=ring_state, tree=tree_fns.update(state.tree, slots, values))

    def sample(key: jax.Array, state: PrioritizedState, batch_size: int, step=0, hyper=None) -> BufferSample:
        """Stratified proportional sampling; ``step`` (updates done) sets β."""
        total = tree_fns.total(state.tree)
        u = stratified_uniforms(key, batch_size, dtype)
        targets = (jnp.arange(batch_size, dtype=dtype) + u) * (total / batch_size)
        slots = tree_fns.find(state.tree, targets)
        probs = tree_fns.get(state.tree, slots) / total
        beta = beta_at(step, setting(hyper, "beta0_complement"), beta_steps, dtype)
        weights = jnp.power(state.ring.size.astype(dtype) * probs, -beta)
        largest = jnp.max(weights)
        # XLA may divide by multiplying with a reciprocal; the largest weight stays exactly 1.
        weights = jnp.where(weights >= largest, 1.0, weights / largest)
        r = state.ring
        experience = nstep.assemble(r.data, slots, r.insert_pos, r.size, n_step,
                                    setting(hyper, "gamma_powers"), demo_size)
        return BufferSample(experience, slots, weights.astype(experience.reward.dtype))

    def set_priorities(state: PrioritizedState, indices: jax.Array, priorities: jax.Array, hyper=None):
        """Sets raw priorities ``p [B] >= 0`` of sampled slots (duplicates: the last wins;
        indices outside ``[0, capacity)`` are skipped).

        Under ``jit``, let everything that reads the sample (its weights included) come
        before this call in data order, as the train step does: a read of the old tree
        scheduled after the update makes XLA keep a whole copy of it.
        """
        p = jnp.asarray(priorities, dtype)
        valid = (indices >= 0) & (indices < capacity)
        return state._replace(
            tree=tree_fns.update(state.tree, indices, leaf_values(p, setting(hyper, "per_alpha"))),
            max_priority=jnp.maximum(state.max_priority, jnp.max(jnp.where(valid, p, 0.0))),
        )

    def load_demos(state: PrioritizedState, items, hyper=None) -> PrioritizedState:
        """Writes the demonstrations into a new state, each at the maximum priority."""
        slots = jnp.arange(demo_size, dtype=jnp.int32)
        fresh = jnp.full((demo_size,), leaf_values(state.max_priority, setting(hyper, "per_alpha")))
        return state._replace(ring=ring.load(state.ring, items),
                              tree=tree_fns.update(state.tree, slots, fresh))

    def num_ready(state: PrioritizedState) -> jax.Array:
        return nstep.num_ready(state.ring, n_step, demo_size)

    def can_sample(state: PrioritizedState, min_size: int) -> jax.Array:
        return (num_ready(state) >= min_size) & (tree_fns.total(state.tree) > 0)

    return Buffer(
        init=init,
        add=add,
        sample=sample,
        can_sample=can_sample,
        num_ready=num_ready,
        capacity=capacity,
        n_step=n_step,
        set_priorities=set_priorities,
        demo_size=demo_size,
        load_demos=load_demos if demo_size else None,
    )
