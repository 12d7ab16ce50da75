"""Gymnasium environments, checked at construction so bad ids fail with one clear line.

``env_snapshot`` / ``restore_env`` save and restore what determines an environment's
future as plain JSON-able data (never pickle): the bit-generator states of its
``np_random`` and action space, and, where the environment keeps its physical state in a
float array ``unwrapped.state`` (the classic-control tasks, Pendulum among them), that
state and the time limit's step count, so a run can stop and resume mid-episode.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

from ddpg_jax.envs.pixels import PixelFrames, register_pixels


class EnvSpec(NamedTuple):
    """What the agent needs to know of an environment."""

    obs_dim: int
    act_dim: int
    action_low: np.ndarray  # [act_dim]
    action_high: np.ndarray  # [act_dim]


def make_env(env_id: str, render_mode: str | None = None) -> tuple[gym.Env, EnvSpec]:
    """Makes ``env_id`` and checks that DDPG can drive it.

    Raises:
      ValueError: unknown id, or an observation/action space DDPG cannot use (the
        action space must be a bounded, flat ``Box``).
    """
    register_pixels(env_id)
    try:
        env = gym.make(env_id, render_mode=render_mode)
    except Exception as e:  # gym.error.Error for unknown ids; others for odd strings
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ValueError(
            f"env_id={env_id!r} is not a registered Gymnasium environment ({reason}); "
            "allowed: an id with a continuous Box action space, e.g. 'Pendulum-v1'"
        ) from None
    act_space, obs_space = env.action_space, env.observation_space
    if not isinstance(act_space, gym.spaces.Box):
        env.close()
        raise ValueError(
            f"env_id={env_id!r} has action space {act_space}; allowed: a continuous Box "
            "action space (DDPG outputs real-valued actions)"
        )
    if len(act_space.shape) != 1 or not (
        np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))
    ):
        env.close()
        raise ValueError(
            f"env_id={env_id!r} has action space {act_space}; allowed: a flat Box with finite bounds"
        )
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        env.close()
        raise ValueError(
            f"env_id={env_id!r} has observation space {obs_space}; allowed: a flat Box"
        )
    if type(env.unwrapped).__name__ == "BipedalWalker":
        env = FreshWorld(env)
    spec = EnvSpec(
        obs_dim=int(obs_space.shape[0]),
        act_dim=int(act_space.shape[0]),
        action_low=np.asarray(act_space.low, np.float64),
        action_high=np.asarray(act_space.high, np.float64),
    )
    return env, spec


class FreshWorld(gym.Wrapper):
    """Gives a Box2D environment a new ``b2World`` at every reset.

    Box2D's results depend on the world's history (the order in which its bodies and
    contacts were made), so without this an episode of BipedalWalker-v3 is not a function
    of its reset's RNG state and its actions: one replayed in a fresh environment drifts
    from the original within about a hundred steps. Gymnasium's LunarLander makes a new
    world in ``reset`` for this reason (Gymnasium issue 728); its BipedalWalker keeps one
    world for the environment's life. With a fresh world per episode, a resumed run
    replays its episode exactly (``env_snapshot`` with ``actions``).
    """

    def reset(self, **kwargs):
        import Box2D  # present wherever a BipedalWalker could be made

        u = self.env.unwrapped
        u._destroy()
        u.world = Box2D.b2World(gravity=u.world.gravity)
        return self.env.reset(**kwargs)


def scale_action(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Maps an actor output ``a ∈ [-1, 1]^A`` to ``low + (a + 1)/2 · (high - low)``."""
    return (low + (np.asarray(action, np.float64) + 1.0) * 0.5 * (high - low)).astype(np.float32)


class EnvStep(NamedTuple):
    """One environment step as both the host loop and the parity run take it."""

    next_obs: np.ndarray  # [obs_dim], what the step returned (the last one of an episode too)
    reward: float
    terminated: bool
    truncated: bool
    policy_obs: np.ndarray  # [obs_dim], what the next action is for: next_obs, or the reset's
    reset_rng: dict[str, Any] | None  # np_random's state just before that reset (None: no reset)

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def step_env(env: gym.Env, spec: EnvSpec, action: np.ndarray) -> EnvStep:
    """Scales ``action`` (in [-1, 1]) to the environment's bounds, steps, and resets at an
    episode end (terminated or truncated), remembering the RNG state the reset began from.

    Args:
      env: an environment that has been reset.
      spec: its ``EnvSpec``.
      action: ``[act_dim]`` in [-1, 1], as the buffer stores it.
    """
    next_obs, reward, terminated, truncated, _ = env.step(
        scale_action(action, spec.action_low, spec.action_high))
    terminated, truncated = bool(terminated), bool(truncated)
    if terminated or truncated:
        reset_rng = env.unwrapped.np_random.bit_generator.state
        policy_obs, _ = env.reset()
    else:
        reset_rng, policy_obs = None, next_obs
    return EnvStep(next_obs, float(reward), terminated, truncated, policy_obs, reset_rng)


def pendulum_angle(obs: np.ndarray) -> np.ndarray:
    """θ in (-π, π] from Pendulum's observation ``[cos θ, sin θ, θ̇]`` (0 is upright)."""
    obs = np.asarray(obs)
    return np.arctan2(obs[..., 1], obs[..., 0])


def _wrapper(env: gym.Env, kind: type) -> gym.Wrapper | None:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, kind):
            return env
        env = env.env
    return None


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    return _wrapper(env, gym.wrappers.TimeLimit)


def _rng_state(rng: np.random.Generator) -> dict[str, Any]:
    return rng.bit_generator.state


def _rng_from_state(like: np.random.Generator, state: Any) -> np.random.Generator:
    """A new generator of ``like``'s kind set to ``state``; raises ValueError if it is not one."""
    rng = np.random.Generator(type(like.bit_generator)())
    try:
        rng.bit_generator.state = state
    except Exception as e:  # numpy raises ValueError, TypeError or KeyError here
        raise ValueError(f"invalid {type(like.bit_generator).__name__} state ({e})") from None
    return rng


def can_snapshot_mid_episode(env: gym.Env) -> bool:
    """Whether ``env_snapshot`` captures a position inside an episode (else only at resets;
    a pixel observation's stacked frames are not captured)."""
    if _wrapper(env, PixelFrames) is not None:
        return False
    state = getattr(env.unwrapped, "state", None)
    return isinstance(state, np.ndarray) and state.dtype.kind == "f"


def env_snapshot(env: gym.Env, reset_rng: dict[str, Any] | None = None,
                 actions: list[np.ndarray] | None = None) -> dict[str, Any]:
    """The environment's future as JSON-able data.

    Args:
      env: an environment that has been reset.
      reset_rng: for environments without a capturable state: the ``np_random`` state
        just before the ``reset()`` that began the current episode, whose first
        observation is the current one. ``restore_env`` then replays that reset.
      actions: with ``reset_rng``, the actions the environment was stepped with since
        that reset (none: at the episode start). ``restore_env`` replays them after the
        reset, so an environment whose state cannot be read out (Box2D's) resumes
        mid-episode too: a Gymnasium environment's episode is a function of its RNG state
        at the reset and the actions taken.

    Returns:
      ``{"np_random", "action_space_rng"}`` plus ``{"state", "elapsed_steps"}``
      (mid-episode) or ``{"reset_rng"}`` and, mid-episode, ``{"actions"}``; with
      neither, the position in the episode is lost (``restore_env`` refuses such a
      snapshot).
    """
    snap: dict[str, Any] = {
        "np_random": _rng_state(env.unwrapped.np_random),
        "action_space_rng": _rng_state(env.action_space.np_random),
    }
    if can_snapshot_mid_episode(env):
        state = env.unwrapped.state
        limit = _time_limit(env)
        # tolist() gives Python floats, which JSON writes with round-trip precision.
        snap["state"] = {"dtype": state.dtype.str, "values": state.tolist()}
        snap["elapsed_steps"] = None if limit is None else int(limit._elapsed_steps)
    elif reset_rng is not None:
        snap["reset_rng"] = reset_rng
        if actions:
            dtype = np.asarray(actions[0]).dtype
            snap["actions"] = {"dtype": dtype.str, "values": [np.asarray(a).tolist() for a in actions]}
    return snap


def snapshot_actions(raw: Any, space: gym.spaces.Space) -> list[np.ndarray]:
    """The ``actions`` of a snapshot as arrays of the action space's shape, or a
    ``ValueError`` saying what does not fit."""
    if raw is None:
        return []
    shape = getattr(space, "shape", None)
    if (
        not isinstance(raw, dict)
        or raw.get("dtype") not in (np.dtype(np.float32).str, np.dtype(np.float64).str)
        or not isinstance(raw.get("values"), list)
    ):
        raise ValueError("environment snapshot's actions are not a list of float arrays")
    try:
        actions = [np.asarray(v, np.dtype(raw["dtype"])) for v in raw["values"]]
    except (TypeError, ValueError):
        raise ValueError("environment snapshot's actions are not a list of float arrays") from None
    if any(a.shape != shape for a in actions):
        raise ValueError(f"environment snapshot's actions do not fit the action shape {list(shape or ())}")
    return actions


def restore_env(env: gym.Env, snap: Any, seed: int) -> np.ndarray | None:
    """Puts a new environment where ``env_snapshot`` left one.

    A bad snapshot raises ``ValueError``; use a fresh ``env`` and drop it on error.

    Args:
      env: a fresh environment from ``make_env`` (this resets it with ``seed`` first).
      snap: what ``env_snapshot`` returned (read back from JSON).
      seed: the run's seed.

    Returns:
      The observation after the replayed reset and actions (``reset_rng`` snapshots),
      else None.

    Raises:
      ValueError: a snapshot that does not fit this environment.
    """
    env.reset(seed=seed)
    if not isinstance(snap, dict):
        raise ValueError("environment snapshot is not a table")
    u = env.unwrapped
    try:
        np_random = _rng_from_state(u.np_random, snap["np_random"])
        action_rng = _rng_from_state(env.action_space.np_random, snap["action_space_rng"])
    except KeyError as e:
        raise ValueError(f"environment snapshot lacks {e}") from None
    limit = _time_limit(env)
    if "state" in snap:
        if not can_snapshot_mid_episode(env):
            raise ValueError("environment snapshot holds a state, but this environment has none")
        raw, elapsed = snap["state"], snap.get("elapsed_steps")
        current = u.state
        # The state's dtype may change within an episode (MountainCarContinuous resets
        # to float64 and steps to float32): the snapshot's own float dtype is restored.
        if (
            not isinstance(raw, dict)
            or raw.get("dtype") not in (np.dtype(np.float32).str, np.dtype(np.float64).str)
            or not isinstance(raw.get("values"), list)
            or len(raw["values"]) != current.size
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in raw["values"])
        ):
            raise ValueError(
                f"environment state does not fit {list(current.shape)} (float32 or float64)"
            )
        if limit is not None and not (
            isinstance(elapsed, int) and not isinstance(elapsed, bool)
            and 0 <= elapsed < (limit._max_episode_steps or 2**62)
        ):
            raise ValueError(f"elapsed_steps={elapsed!r} does not fit the time limit")
        u.state = np.asarray(raw["values"], np.dtype(raw["dtype"])).reshape(current.shape)
        if limit is not None:
            limit._elapsed_steps = elapsed
        u.np_random = np_random
        env.action_space.np_random.bit_generator.state = action_rng.bit_generator.state
        return None
    if "reset_rng" in snap:
        reset_rng = _rng_from_state(u.np_random, snap["reset_rng"])
        u.np_random = reset_rng
        obs, _ = env.reset()
        for k, action in enumerate(snapshot_actions(snap.get("actions"), env.action_space)):
            obs, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                raise ValueError(f"replaying the episode's actions ended it at step {k + 1}")
        if _rng_state(u.np_random) != snap["np_random"]:
            raise ValueError("replaying the reset did not reproduce the environment's RNG state")
        env.action_space.np_random.bit_generator.state = action_rng.bit_generator.state
        return obs
    raise ValueError(
        "it was written mid-episode of an environment whose state cannot be captured; "
        "only its checkpoints at episode starts can be resumed"
    )
