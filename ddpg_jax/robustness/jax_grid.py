"""A robustness grid on a JAX environment: every cell and episode in one jitted call.

The conditions are data of the environment's state (``envs.perturbed``), so the grid is
``vmap`` over cells of ``vmap`` over the evaluation's fixed starts (those of Gymnasium's
``reset(seed=eval_seed + i)``, as ``ondevice.scan.make_evaluate`` runs them), scanned to
the time limit, with the deterministic actor. Episode ``i``'s noise key is
``fold_in(PRNGKey(eval_seed), i)`` in every cell and run (common random numbers: cells
differ by their condition, not by their draws).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.envs import make_jax_env
from ddpg_jax.envs.perturbed import Condition, make_perturbed


def stack_conditions(cells: list[dict[str, float]], physical: list[str], dtype: Any) -> Condition:
    """``[C]``-stacked ``Condition`` of the cells (``grid.Grid.cells``)."""
    column = lambda name, dt: jnp.asarray([cell[name] for cell in cells], dt)  # noqa: E731
    return Condition(column("obs_noise", dtype), column("action_noise", dtype),
                     column("latency", jnp.int32), {k: column(k, dtype) for k in physical})


def make_grid_returns(env_id: str, ts: Any, cells: list[dict[str, float]], episodes: int,
                      eval_seed: int, dtype: Any = jnp.float32):
    """``returns(policy) -> [C, episodes]``, jitted: each cell's episode returns.

    Args:
      env_id: a JAX environment's id (``envs.JAX_ENVS``).
      ts: the run's ``TrainStep`` (its ``agent.act``).
      cells: the grid's cells (every condition of ``env_id`` -> a value).
      episodes: evaluation episodes per cell.
      eval_seed: episode ``i`` starts from ``reset(seed=eval_seed + i)``.
    """
    env = make_jax_env(env_id, dtype)
    spec = env.spec
    perturbed = make_perturbed(env_id, env, int(max(c["latency"] for c in cells)), dtype)
    physical = list(perturbed.nominal().physical)
    conditions = stack_conditions(cells, physical, dtype)
    starts = spec.eval_starts(episodes, eval_seed)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(eval_seed), i))(jnp.arange(episodes))
    low, high = jnp.asarray(spec.action_low, dtype), jnp.asarray(spec.action_high, dtype)

    def cell(policy, condition):
        states, obs = jax.vmap(perturbed.reset_in, in_axes=(None, 0, 0))(condition, starts, keys)

        def step(c, _):
            states, obs, active, ret = c
            action = ts.agent.act(policy, obs)
            states, obs, reward, terminated, truncated = jax.vmap(perturbed.step)(
                states, low + (action + 1.0) * 0.5 * (high - low))
            ret = ret + jnp.where(active, reward, 0)
            return (states, obs, active & ~(terminated | truncated), ret), None

        start = (states, obs, jnp.ones((episodes,), bool), jnp.zeros((episodes,), dtype))
        (_, _, _, ret), _ = jax.lax.scan(step, start, None, length=spec.max_episode_steps)
        return ret

    run = jax.jit(jax.vmap(cell, in_axes=(None, 0)))
    return lambda policy: np.asarray(run(policy, conditions), np.float64)
