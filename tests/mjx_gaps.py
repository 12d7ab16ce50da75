"""The MJX tasks against Gymnasium's MuJoCo environments from the same ``qpos``/``qvel``
under the same actions (used by ``tests/test_mjx_env.py`` and
``experiments/envs/mjx_gaps.py``).

Two comparisons over ``steps`` random actions from Gymnasium's ``reset(seed=seed)``:
``free``, each simulator running on from its own state (the gaps grow as the
trajectories separate), and ``synced``, each step of the MJX task started from Gymnasium's
state of that step (its ``qpos``, ``qvel`` and solver warm start): the one-step gap.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import jax
import numpy as np

from ddpg_jax.envs.mjx_env import make_mjx_task


def _gym_state(env) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = env.unwrapped.data
    return d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy()


def _row(state, obs, reward, terminated, ref) -> dict[str, Any]:
    qpos, qvel, obs_ref, reward_ref, terminated_ref = ref
    return {"qpos": float(np.max(np.abs(np.asarray(state.qpos, np.float64) - qpos))),
            "qvel": float(np.max(np.abs(np.asarray(state.qvel, np.float64) - qvel))),
            "obs": float(np.max(np.abs(np.asarray(obs, np.float64) - obs_ref))),
            "reward": float(abs(float(reward) - reward_ref)),
            "terminated_agree": bool(bool(terminated) == terminated_ref)}


def gaps(env_id: str, dtype: Any, steps: int = 100, seed: int = 0, task=None) -> dict[str, Any]:
    """Per-step gaps, ``{"reset_obs": float, "free": [rows], "synced": [rows]}``; a row
    holds the max ``|qpos|``, ``|qvel|`` and observation differences, the reward's and
    whether ``terminated`` agrees. Call in float64 inside ``jax.enable_x64(True)``."""
    task = task or make_mjx_task(env_id, dtype)
    step, reset_to = jax.jit(task.step), jax.jit(task.reset_to)
    env = gym.make(env_id).unwrapped
    obs_ref, _ = env.reset(seed=seed)
    qpos, qvel, _ = _gym_state(env)
    state, obs = reset_to(qpos, qvel)
    out = {"reset_obs": float(np.max(np.abs(np.asarray(obs, np.float64) - obs_ref))),
           "free": [], "synced": []}
    actions = np.random.default_rng(seed).uniform(task.action_low, task.action_high,
                                                  (steps, task.act_dim))
    for action in actions.astype(np.float32):
        synced, _ = reset_to(*_gym_state(env))
        obs_ref, reward_ref, terminated_ref, _, _ = env.step(action)
        ref = (*_gym_state(env)[:2], obs_ref, float(reward_ref), bool(terminated_ref))
        state, obs, reward, terminated, _ = step(state, action)
        out["free"].append(_row(state, obs, reward, terminated, ref))
        out["synced"].append(_row(*step(synced, action)[:4], ref))
    env.close()
    return out


def summary(result: dict[str, Any]) -> dict[str, Any]:
    """The maxima over the steps of each comparison, and the steps where ``terminated``
    disagrees."""
    out: dict[str, Any] = {"reset_obs": result["reset_obs"]}
    for kind in ("free", "synced"):
        rows = result[kind]
        out[kind] = {key: max(r[key] for r in rows) for key in ("qpos", "qvel", "obs", "reward")}
        out[kind]["terminated_disagree"] = [i for i, r in enumerate(rows) if not r["terminated_agree"]]
    return out
