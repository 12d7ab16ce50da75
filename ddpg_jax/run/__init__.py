"""One run lifecycle for every loop.

- ``rundir``: the run directory, the rule that an earlier run is never replaced by
  accident, and the lock that keeps a second writer out;
- ``files``: ``config.json``, an on-device run's ``batch.json`` and the final outputs
  (``eval.json``, ``rewards.png``, ``timing.json``);
- ``payload``: the one checkpoint format (train state, next action, observation, the
  loop's ``Counters``, a Gymnasium snapshot or a JAX environment state);
- ``rule``: what may change on ``--resume`` (``RESUME_MUTABLE``) and when a run is done;
- ``resume``: reading a run back for ``--resume`` (every check before any file changes);
- ``health``: the finiteness scan and ``TrainingDiverged``;
- ``load``: ``load_run``, a run's config and trained state for evaluation.
"""

from ddpg_jax.lazy import lazy_exports

# Imported on first use: the run directory's helpers need neither jax nor gymnasium.
_EXPORTS = {
    "read_config": "ddpg_jax.run.files",
    "write_batch": "ddpg_jax.run.files",
    "write_config": "ddpg_jax.run.files",
    "write_outputs": "ddpg_jax.run.files",
    "TrainingDiverged": "ddpg_jax.errors",
    "check_health": "ddpg_jax.run.health",
    "divergence": "ddpg_jax.run.health",
    "non_finite_parts": "ddpg_jax.run.health",
    "NonFiniteParameters": "ddpg_jax.errors",
    "load_run": "ddpg_jax.run.load",
    "GYMNASIUM": "ddpg_jax.run.payload",
    "JAX": "ddpg_jax.run.payload",
    "Counters": "ddpg_jax.run.payload",
    "save_payload": "ddpg_jax.run.payload",
    "template": "ddpg_jax.run.payload",
    "ResumePoint": "ddpg_jax.run.resume",
    "commit_point": "ddpg_jax.run.resume",
    "read_point": "ddpg_jax.run.resume",
    "restore_gym_env": "ddpg_jax.run.resume",
    "RESUME_MUTABLE": "ddpg_jax.run.rule",
    "check_not_finished": "ddpg_jax.run.rule",
    "check_same_run": "ddpg_jax.run.rule",
    "resume_config": "ddpg_jax.run.rule",
    "with_changes": "ddpg_jax.run.rule",
    "CHECKPOINT_DIR": "ddpg_jax.run.rundir",
    "FINAL_FILES": "ddpg_jax.run.rundir",
    "RunDirBusy": "ddpg_jax.errors",
    "default_run_dir": "ddpg_jax.run.rundir",
    "lock_run_dir": "ddpg_jax.run.rundir",
    "prepare_run_dir": "ddpg_jax.run.rundir",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
