"""Deterministic evaluation: metrics every environment has, plus per-environment extras.

Episode ``i`` of an evaluation starts from ``reset(seed=eval_seed + i)``, so every
evaluation, run and implementation is compared on the same start states. The policy is
the actor's output without noise; the episodes run in lockstep so the actor is called
once per time step for all of them.

Every environment gets the return and the episode length. An environment may add its own
metrics through its JAX environment's spec (``envs.extra_metrics(env_id)``), the same
definition the on-device loop's evaluation uses.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.atomic import atomic_path
from ddpg_jax.envs import episode_metrics, extra_metrics, make_env, scale_action

Policy = Callable[[np.ndarray], np.ndarray]  # obs [N, obs_dim] -> action [N, act_dim] in [-1, 1]


def evaluate(policy: Policy, env_id: str, episodes: int, eval_seed: int,
             progress: Callable[[int], None] | None = None, record: bool = False,
             wrap: Callable[[Any, int], Any] | None = None) -> dict[str, Any]:
    """Runs ``episodes`` deterministic episodes and returns the metrics.

    Args:
      policy: maps observations ``[N, obs_dim]`` to actions ``[N, act_dim]`` in [-1, 1].
      env_id: the Gymnasium id.
      episodes: number of episodes.
      eval_seed: episode ``i`` starts from ``reset(seed=eval_seed + i)``.
      progress: called after each time step with the environment steps run so far
        (over all episodes).
      record: also return the episodes' transitions (``transitions``).
      wrap: ``wrap(env, i)`` -> the environment episode ``i`` runs in (Gymnasium
        wrappers of a robustness condition; None: the environment as made).

    Returns:
      On every environment ``mean_return``, ``std_return``, ``returns`` (per episode) and
      ``mean_length`` (steps per episode); then the mean over episodes of each of
      ``envs.extra_metrics(env_id)`` (none for most environments). With ``record``,
      ``transitions``: per episode a dict of ``demos.FIELDS`` arrays ``[T, ...]``, the
      action in the actor's [-1, 1] (as the replay buffer stores it).
    """
    envs, specs = zip(*(make_env(env_id) for _ in range(episodes)))
    if wrap is not None:
        envs = tuple(wrap(env, i) for i, env in enumerate(envs))
    spec = specs[0]
    extras = extra_metrics(env_id)
    obs = np.stack([env.reset(seed=eval_seed + i)[0] for i, env in enumerate(envs)])
    active = np.ones(episodes, bool)
    returns = np.zeros(episodes)
    steps = np.zeros(episodes, np.int64)
    seen: list[list[np.ndarray]] = [[] for _ in range(episodes)]  # per episode: obs
    applied: list[list[np.ndarray]] = [[] for _ in range(episodes)]  # per episode: actions
    steps_of: list[list[tuple]] = [[] for _ in range(episodes)]  # per episode, with record
    while active.any():
        actions = np.asarray(policy(obs.astype(np.float32)))
        for i in np.flatnonzero(active):
            env_action = scale_action(actions[i], spec.action_low, spec.action_high)
            if extras:
                seen[i].append(obs[i].copy())
                applied[i].append(env_action)
            next_obs, reward, terminated, truncated, _ = envs[i].step(env_action)
            if record:
                steps_of[i].append((obs[i].copy(), np.asarray(actions[i]), reward, next_obs,
                                    terminated, truncated))
            returns[i] += float(reward)
            steps[i] += 1
            obs[i] = next_obs
            if terminated or truncated:
                active[i] = False
        if progress is not None:
            progress(int(steps.sum()))
    for env in envs:
        env.close()
    result: dict[str, Any] = {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "returns": [float(r) for r in returns],
        "mean_length": float(np.mean(steps)),
    }
    per_episode = [episode_metrics(extras, seen[i], applied[i]) for i in range(episodes)]
    for name in extras:
        result[name] = float(np.mean([m[name] for m in per_episode]))
    if record:
        result["transitions"] = [_columns(episode) for episode in steps_of]
    return result


def _columns(steps: list[tuple]) -> dict[str, np.ndarray]:
    """One episode's ``(obs, action, reward, next_obs, terminated, truncated)`` tuples as
    float32 arrays, the names of ``demos.FIELDS``."""
    names = ("obs", "action", "reward", "next_obs", "terminated", "truncated")
    return {name: np.asarray([step[k] for step in steps], np.float32) for k, name in enumerate(names)}


def convergence_step(
    steps: Sequence[int], returns: Sequence[float], fraction: float = 0.9
) -> int | None:
    """The step of the first evaluation that reaches ``fraction`` of the way from the
    first evaluation's return to the best one.

    The tutorial's "steps to reach 90% of the best performance", measured from where
    the run started, so that it works for negative returns (Pendulum) as for positive
    ones: the threshold is ``first + fraction · (best - first)``.

    Returns:
      That step; None when there are no evaluations or the run never improved (the best
      return is the first one), where a convergence step would mean nothing.
    """
    if len(returns) == 0:
        return None
    first, best = float(returns[0]), float(max(returns))
    if best == first:
        return None
    threshold = first + fraction * (best - first)
    for s, r in zip(steps, returns):
        if r >= threshold:
            return int(s)
    return None  # unreachable: the best evaluation meets its own threshold


def render_video(
    policy: Policy, env_id: str, path: str | Path, seed: int = 0, fps: int = 30
) -> Path:
    """Renders one deterministic episode to a GIF or MP4 (by the suffix of ``path``).

    Uses ``render_mode="rgb_array"``, so no display is needed; the file is written
    atomically.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"video={str(path)!r} has suffix {suffix!r}; allowed: '.gif' or '.mp4'")
    import imageio.v2 as imageio

    # pygame's SDL needs no display for rgb_array frames; without a driver it probes one
    # and prints a harmless but alarming "XDG_RUNTIME_DIR is invalid" line.
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    env, spec = make_env(env_id, render_mode="rgb_array")
    obs, _ = env.reset(seed=seed)
    frames = [env.render()]
    done = False
    while not done:
        action = np.asarray(policy(obs[None].astype(np.float32)))[0]
        obs, _, terminated, truncated, _ = env.step(
            scale_action(action, spec.action_low, spec.action_high)
        )
        frames.append(env.render())
        done = terminated or truncated
    env.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".tmp" + suffix) as tmp:  # imageio picks the format by suffix
        if suffix == ".gif":
            imageio.mimsave(tmp, frames, duration=1000 / fps, loop=0)
        else:
            imageio.mimsave(tmp, frames, fps=fps, macro_block_size=1)
    return path
