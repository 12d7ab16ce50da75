"""A run's trained state for evaluation: its config and a checkpoint's train state."""

from __future__ import annotations

from pathlib import Path

import jax

from ddpg_jax.checkpoint import list_checkpoints, load_checkpoint, read_header
from ddpg_jax.config import Config
from ddpg_jax.envs import make_env
from ddpg_jax.errors import NonFiniteParameters
from ddpg_jax.run.files import read_config
from ddpg_jax.run.health import non_finite_parts
from ddpg_jax.run.payload import JAX, env_kind, template
from ddpg_jax.run.rule import check_same_run
from ddpg_jax.run.rundir import CHECKPOINT_DIR
from ddpg_jax.train_step import TrainState, TrainStep, train_step_for


def _template(config: Config, ts: TrainStep, obs_dim: int, act_dim: int, kind: str):
    if kind != JAX:
        return template(ts, obs_dim, act_dim)
    from ddpg_jax.envs import jax_env_template
    from ddpg_jax.envs.perturbed import config_training_env

    return template(ts, obs_dim, act_dim, jax_env_template(config_training_env(config)))


def load_run(run_dir: str | Path, checkpoint: str | Path | None = None) -> tuple[Config, TrainStep, TrainState]:
    """Loads a run's config and checkpointed state (by default its newest checkpoint).

    Raises:
      ValueError: a missing or invalid ``config.json``, or a bad checkpoint; one with
        non-finite parameters is ``NonFiniteParameters``.
    """
    run_dir = Path(run_dir)
    config = read_config(run_dir)
    if checkpoint is None:
        found = list_checkpoints(run_dir / CHECKPOINT_DIR)
        if not found:
            raise ValueError(f"run_dir={str(run_dir)!r} holds no checkpoint ({CHECKPOINT_DIR}/step-*.npz)")
        checkpoint = found[-1][1]
    env, spec = make_env(config.gym_id)
    env.close()
    ts = train_step_for(config, spec.obs_dim, spec.act_dim)
    kind = env_kind(read_header(checkpoint))
    tree, header = load_checkpoint(checkpoint, _template(config, ts, spec.obs_dim, spec.act_dim, kind))
    check_same_run(header["config"], config, Path(checkpoint))
    bad = non_finite_parts(tree["state"])
    if bad:
        raise NonFiniteParameters(
            f"checkpoint {str(checkpoint)!r} holds non-finite values in {bad[0]}; "
            "allowed: a checkpoint with finite parameters (training never writes another)"
        )
    return config, ts, jax.device_put(tree["state"])
