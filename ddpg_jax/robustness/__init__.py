"""Robustness of trained policies: each run's final policy evaluated over a grid of
conditions (observation noise, action noise, action latency, and an environment's
physical parameters, ``env_params``).

``evaluate_robustness(run_dirs, grid)`` reads each run's final checkpoint (the one at
its ``total_steps``), evaluates it deterministically in every cell, and writes
``robustness.csv``, ``robustness.json`` and ``robustness.png`` (``report``). On a JAX
environment the whole grid is one jitted call per run (``jax_grid``); on any other
Gymnasium environment, or with ``gymnasium=True``, each cell is the run's usual
evaluation inside Gymnasium wrappers (``gym_grid``). Several runs give the IQM over runs
and a 95% bootstrap CI per cell.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.robustness.grid import DEFAULT_SWEEPS, Grid, make_grid
from ddpg_jax.robustness.report import FILES, summarize, table_text, write_outputs

__all__ = ["DEFAULT_SWEEPS", "FILES", "Grid", "default_out", "evaluate_robustness", "make_grid", "table_text"]


def default_out(run_dirs: list[Path]) -> Path:
    """``RUN_DIR/robustness`` for one run; ``robustness`` beside the first run for several."""
    first = Path(run_dirs[0]).resolve()
    return first / "robustness" if len(run_dirs) == 1 else first.parent / "robustness"


def _check_runs(run_dirs: list[Path], episodes: int | None, gymnasium: bool):
    from ddpg_jax.run.rundir import final_checkpoint

    configs = [final_checkpoint(Path(d)) for d in run_dirs]
    env_ids = {c.gym_id for c, _ in configs}
    if len(env_ids) > 1:
        raise ValueError(f"runs of {len(env_ids)} environments ({', '.join(sorted(env_ids))}); "
                         "allowed: runs of one environment")
    if episodes is not None and not 1 <= episodes <= 10_000:
        raise ValueError(f"episodes={episodes!r} is invalid; allowed: an integer in [1, 10000]")
    from ddpg_jax.envs import JAX_ENVS

    first = configs[0][0]
    on_jax = first.env_id in JAX_ENVS and not first.pixels and not gymnasium
    return configs, first, on_jax


def evaluate_robustness(run_dirs: list[str | Path], grid: list[str] | None = None, *,
                        episodes: int | None = None, out: str | Path | None = None,
                        gymnasium: bool = False) -> dict[str, Any]:
    """Evaluates each run's final policy over the grid and writes the table and figure.

    Args:
      run_dirs: run directories of one environment, each with its final checkpoint.
      grid: ``--grid`` items, ``"NAME=V1,V2,..."``, one or two (None: ``DEFAULT_SWEEPS``,
        each axis alone).
      episodes: episodes per cell (default: the first run's ``eval_episodes``), from the
        first run's ``eval_seed``.
      out: the directory to write (default: ``default_out``).
      gymnasium: evaluate in Gymnasium with wrappers even where a JAX environment exists.

    Returns:
      ``robustness.json``'s contents plus ``"paths"`` (the files written) and ``"table"``.

    Raises:
      ValueError: one line for a run without a final checkpoint, runs of several
        environments, an unknown axis or a value out of its bounds; nothing is written.
    """
    from ddpg_jax.atomic import check_writable
    from ddpg_jax.env_params import axes, physical

    run_dirs = [Path(d) for d in run_dirs]
    configs, first, on_jax = _check_runs(run_dirs, episodes, gymnasium)
    the_grid = make_grid(first.gym_id, grid)
    if not on_jax and physical(first.env_id) and any(k in the_grid.axes for k in physical(first.env_id)):
        raise ValueError(f"grid: a physical parameter ({', '.join(physical(first.env_id))}) needs "
                         f"the JAX {first.env_id}; allowed: without --gymnasium, or obs_noise, "
                         "action_noise, latency")
    out = Path(out) if out is not None else default_out(run_dirs)
    for name in FILES:
        check_writable(out / name)
    episodes = episodes or first.eval_episodes
    returns = np.stack([_run_returns(d, ckpt, the_grid, episodes, first.eval_seed, on_jax)
                        for d, (_, ckpt) in zip(run_dirs, configs, strict=True)])
    statistic = "iqm_return" if len(run_dirs) > 1 else "mean_return"
    meta = {"env_id": first.gym_id, "runs": [str(d) for d in run_dirs], "episodes": episodes,
            "eval_seed": first.eval_seed, "path": "jax" if on_jax else "gymnasium",
            "statistic": statistic, "nominal": axes(first.gym_id)}
    rows = summarize(the_grid, returns)
    paths = write_outputs(out, the_grid, rows, meta)
    return {**meta, "cells": rows, "paths": [str(p) for p in paths],
            "table": table_text(the_grid, rows, statistic)}


def _run_returns(run_dir: Path, checkpoint: Path, grid: Grid, episodes: int, eval_seed: int,
                 on_jax: bool) -> np.ndarray:
    """``[cells, episodes]`` returns of one run's final policy."""
    import jax

    from ddpg_jax.run import load_run

    config, ts, state = load_run(run_dir, checkpoint)
    policy = ts.agent.policy_of(state.agent)
    if on_jax:
        from ddpg_jax.robustness.jax_grid import make_grid_returns

        return make_grid_returns(config.env_id, ts, grid.cells, episodes, eval_seed)(policy)
    from ddpg_jax.robustness.gym_grid import grid_returns

    act = jax.jit(ts.agent.act)
    return grid_returns(lambda obs: act(policy, obs), config.gym_id, grid.cells, episodes, eval_seed)
