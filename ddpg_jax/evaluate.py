"""Deterministic evaluation with the tutorial's metrics, and rendering a policy to video.

Episode ``i`` of an evaluation starts from ``reset(seed=eval_seed + i)``, so every
evaluation, run and implementation is compared on the same start states. The policy is
the actor's output without noise; the episodes run in lockstep so the actor is called
once per time step for all of them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.atomic import atomic_path
from ddpg_jax.envs import make_env, pendulum_angle, scale_action

UPRIGHT_RAD = np.pi / 18  # 10°

Policy = Callable[[np.ndarray], np.ndarray]  # obs [N, obs_dim] -> action [N, act_dim] in [-1, 1]


def evaluate(policy: Policy, env_id: str, episodes: int, eval_seed: int,
             progress: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Runs ``episodes`` deterministic episodes and returns the metrics.

    Args:
      policy: maps observations ``[N, obs_dim]`` to actions ``[N, act_dim]`` in [-1, 1].
      env_id: the Gymnasium id.
      episodes: number of episodes.
      eval_seed: episode ``i`` starts from ``reset(seed=eval_seed + i)``.
      progress: called after each time step with the environment steps run so far
        (over all episodes).

    Returns:
      ``mean_return``, ``std_return``, ``returns`` (per episode), ``mean_steps``,
      ``mean_abs_torque`` (mean |action| as applied to the env), and for Pendulum
      ``upright_share`` (share of steps with |θ| < 10° in the state the action is taken in).
    """
    envs, specs = zip(*(make_env(env_id) for _ in range(episodes)))
    spec = specs[0]
    is_pendulum = env_id.startswith("Pendulum")
    obs = np.stack([env.reset(seed=eval_seed + i)[0] for i, env in enumerate(envs)])
    active = np.ones(episodes, bool)
    returns = np.zeros(episodes)
    steps = np.zeros(episodes, np.int64)
    upright = np.zeros(episodes)
    abs_torque = np.zeros(episodes)
    while active.any():
        actions = np.asarray(policy(obs.astype(np.float32)))
        for i in np.flatnonzero(active):
            env_action = scale_action(actions[i], spec.action_low, spec.action_high)
            if is_pendulum:
                upright[i] += abs(pendulum_angle(obs[i])) < UPRIGHT_RAD
            abs_torque[i] += float(np.mean(np.abs(env_action)))
            next_obs, reward, terminated, truncated, _ = envs[i].step(env_action)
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
        "mean_steps": float(np.mean(steps)),
        "mean_abs_torque": float(np.mean(abs_torque / steps)),
    }
    if is_pendulum:
        result["upright_share"] = float(np.mean(upright / steps))
    return result


def convergence_step(
    steps: Sequence[int], returns: Sequence[float], fraction: float = 0.9
) -> int | None:
    """Env steps until an evaluation first reaches ``fraction`` of the best improvement.

    The tutorial's "steps to reach 90% of the best performance". Pendulum's returns are
    negative, so 90% is taken of the way from the first evaluation to the best one:
    the threshold is ``first + fraction · (best - first)``.

    Returns:
      The step of the first evaluation at or above the threshold (None if no evaluations).
    """
    if len(returns) == 0:
        return None
    first, best = float(returns[0]), float(max(returns))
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
