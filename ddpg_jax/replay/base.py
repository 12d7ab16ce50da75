"""The replay interface: what a buffer stores, what it returns, its functions. The
validation of replay settings (shared with ``Config``) is ``ddpg_jax.replay_settings``."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

from ddpg_jax.replay_settings import check_demo_size, check_n_step, check_per  # noqa: F401 (the buffers' imports)

if TYPE_CHECKING:  # annotations only: jax is slow to import
    import jax


class Transition(NamedTuple):
    """One stored step. ``terminated`` is 1.0 where bootstrapping must stop.

    Shapes (one item): obs ``[obs_dim]``, action ``[act_dim]`` (unscaled, in [-1, 1]),
    reward ``[]``, next_obs ``[obs_dim]``, terminated ``[]``, episode_end ``[]``.

    ``episode_end`` is 1.0 on the last step of an episode, terminated or truncated
    alike: n-step windows (``replay.nstep``) stop there.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    episode_end: jax.Array


class Batch(NamedTuple):
    """A batch of (n-step) transitions, what an update learns from.

    obs/next_obs ``[B, obs_dim]``, action ``[B, act_dim]`` (in [-1, 1]), reward ``[B]``
    (the discounted m-step return), discount ``[B]``: the multiplier of
    ``Q'(next_obs, μ'(next_obs))``, ``γ^m (1 - terminated)``.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    discount: jax.Array


class BufferSample(NamedTuple):
    """A sampled ``Batch``, its start slots ``indices [B]`` and importance weights
    ``weights [B]`` (ones for uniform sampling)."""

    experience: Batch
    indices: jax.Array
    weights: jax.Array


class Buffer(NamedTuple):
    """Pure replay functions; none is jitted (the caller jits and donates the state).

    - ``init(example) -> state``: ``example`` is one ``Transition`` (no batch axis).
    - ``add(state, item, hyper=None) -> state``: writes one transition.
    - ``sample(key, state, batch_size, step, hyper=None) -> BufferSample``: ``step`` is
      the number of updates done so far (the prioritized buffer's β schedule follows
      it). Call only when ``can_sample(state, 1)``.
    - ``can_sample(state, min_size) -> bool []``: at least ``min_size`` ready items.
    - ``num_ready(state) -> int32 []``: items that can be sampled.
    - ``set_priorities(state, indices, priorities, hyper=None) -> state``, prioritized
      buffers only (None otherwise): ``priorities [B] >= 0`` for the slots
      ``indices [B]`` of the last sample; indices outside ``[0, capacity)`` are skipped.

    - ``load_demos(state, items, hyper=None) -> state``, buffers with ``demo_size > 0``
      only: writes ``items`` (a ``Transition`` of leaves ``[demo_size, ...]``) into the
      first slots of a new state, before any ``add``; ``add`` never overwrites them, and
      ``sample`` draws them with the rest. Slots ``< demo_size`` of a sample are demos.

    ``hyper`` is the run's ``Hyperparams`` (γ's powers, PER's α and β0 as arrays); None
    uses the values the buffer was built with.
    """

    init: Callable[[Transition], Any]
    add: Callable[[Any, Transition], Any]
    sample: Callable[..., BufferSample]
    can_sample: Callable[[Any, int], jax.Array]
    num_ready: Callable[[Any], jax.Array]
    capacity: int
    n_step: int
    set_priorities: Callable[[Any, jax.Array, jax.Array], Any] | None = None
    demo_size: int = 0
    load_demos: Callable[..., Any] | None = None

    @property
    def prioritized(self) -> bool:
        return self.set_priorities is not None
