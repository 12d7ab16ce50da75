"""A Gymnasium vector environment of many seeded runs, each sub-environment the one its
run would step alone.

``make_vector_env(env_id, seeds, mode)`` builds a ``SyncVectorEnv`` (``mode="sync"``) or
an ``AsyncVectorEnv`` (``"async"``: one process per sub-environment, for environments
whose step is expensive) with ``AutoresetMode.SAME_STEP``: a sub-environment that ends an
episode is reset within the same ``step``, which returns the reset observation and puts
the episode's last one in ``info["final_obs"]``, exactly as ``step_env`` resets a single
run's environment (``reset()`` with no seed, so its ``np_random`` goes on). The loop thus
stores ``(obs, action, reward, final_obs)`` and never a transition across the boundary.

Each sub-environment is wrapped in ``RunEnv``, which seeds its action space as a single
run does and keeps what a checkpoint needs (the ``np_random`` state before its last
reset and the actions since, so that an environment whose state cannot be read out is
replayed to where it was); the loop reaches it through ``call`` / ``set_attr``, which
both vector classes offer, so snapshots and restores work across processes too.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from ddpg_jax.envs.gym_env import (
    can_snapshot_mid_episode,
    env_snapshot,
    make_env,
    restore_env,
    snapshot_actions,
)

VECTOR_MODES = ("sync", "async")
# A fresh process (not a fork of one running JAX's threads) for each async sub-environment.
ASYNC_CONTEXT = "forkserver"


class RunEnv(gym.Wrapper):
    """One run's environment inside a vector environment (see the module docstring)."""

    def __init__(self, env: gym.Env, seed: int):
        super().__init__(env)
        env.action_space.seed(seed)  # as the single run seeds it (after its first reset)
        self.reset_rng: dict[str, Any] | None = None
        self.actions: list[np.ndarray] = []  # since the last reset, where the state is opaque
        self.opaque = True  # known after the first reset (a state may only exist from then)
        self.pending: Any = None  # (snapshot, seed, obs) for ``restore_pending``

    def reset(self, **kwargs):
        if kwargs.get("seed") is not None:  # the RNG a seeded reset starts from
            self.reset_rng = gym.utils.seeding.np_random(kwargs["seed"])[0].bit_generator.state
        else:
            rng = getattr(self.env.unwrapped, "_np_random", None)
            self.reset_rng = None if rng is None else rng.bit_generator.state
        self.actions = []
        out = self.env.reset(**kwargs)
        self.opaque = not can_snapshot_mid_episode(self.env)
        return out

    def step(self, action):
        if self.opaque:
            self.actions.append(np.array(action, copy=True))
        return self.env.step(action)

    def snapshot(self) -> dict[str, Any]:
        """``env_snapshot``: the state itself, or (an opaque state) the last reset's RNG
        state and the actions since, which ``restore_env`` replays."""
        if not self.opaque:
            return env_snapshot(self.env)
        return env_snapshot(self.env, self.reset_rng, self.actions)

    def restore_pending(self) -> str | None:
        """Restores ``pending = (snapshot, seed, obs)`` (``restore_env``); returns why it
        cannot (a replayed reset must give ``obs``), or None."""
        snap, seed, obs = self.pending
        self.pending = None
        try:
            replayed = restore_env(self.env, snap, seed)
        except ValueError as e:
            return str(e)
        if replayed is not None and not np.array_equal(np.asarray(replayed, np.float32), obs):
            return "replaying the environment's reset gave another observation"
        if isinstance(snap, dict) and "reset_rng" in snap:
            self.reset_rng = snap["reset_rng"]
            self.actions = snapshot_actions(snap.get("actions"), self.env.action_space)
        return None


def _factory(env_id: str, seed: int):
    def make() -> RunEnv:
        return RunEnv(make_env(env_id)[0], seed)

    return make


def check_vector_mode(mode: str, env_id: str) -> None:
    """Raises unless ``mode`` is one of ``VECTOR_MODES`` and ``env_id`` can use it: an
    async sub-environment is made in a fresh process, so its id must be registered on
    import (by Gymnasium or an importable module), not at run time in this one."""
    if mode not in VECTOR_MODES:
        raise ValueError(f"vector={mode!r} is invalid; allowed: {', '.join(VECTOR_MODES)}")
    if mode != "async":
        return
    try:
        entry = gym.spec(env_id).entry_point
    except Exception:  # an unknown id: make_env names it
        return
    module = entry.split(":")[0] if isinstance(entry, str) else getattr(entry, "__module__", "")
    if not isinstance(entry, str) or module == "__main__":
        raise ValueError(
            f"vector='async' is invalid for env_id={env_id!r}: it is registered at run time "
            f"({entry!r}), so the async workers' fresh processes cannot make it; allowed: "
            "--vector sync, or an id registered on import")


def make_vector_env(env_id: str, seeds: list[int], mode: str = "sync") -> gym.vector.VectorEnv:
    """The vector environment of ``seeds``' runs (not yet reset: ``reset(seed=seeds)``)."""
    check_vector_mode(mode, env_id)
    fns = [_factory(env_id, s) for s in seeds]
    if mode == "sync":
        return SyncVectorEnv(fns, copy=True, autoreset_mode=AutoresetMode.SAME_STEP)
    return AsyncVectorEnv(fns, copy=True, context=ASYNC_CONTEXT,
                          autoreset_mode=AutoresetMode.SAME_STEP)


def final_observations(next_obs: np.ndarray, done: np.ndarray, info: dict[str, Any]) -> np.ndarray:
    """``[R, obs_dim]``: each run's observation the step returned, the episode's last one
    where it ended (``info["final_obs"]``, SAME_STEP) instead of the reset's."""
    out = np.array(next_obs, copy=True)
    if done.any():
        for i in np.flatnonzero(done):
            out[i] = info["final_obs"][i]
    return out
