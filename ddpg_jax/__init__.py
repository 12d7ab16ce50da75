"""ddpg_jax: DDPG (Lillicrap et al., 2015) as pure JAX functions.

The names a script uses, imported on first use (so ``import ddpg_jax`` and the command
line stay fast; jax loads with the first name that needs it)::

    from ddpg_jax import Config, train, load_run, evaluate

- configuration: ``Config``;
- running: ``train`` (the host loop over a Gymnasium environment, writing a run
  directory), ``load_run`` (a run's config, train step and checkpointed state),
  ``evaluate`` (deterministic episodes of a policy), ``evaluate_run`` (a run directory's
  checkpoint, as ``ddpg-jax evaluate``), ``render_video``, ``plot_runs``, ``export_run``
  (a finished run's actor as ONNX, a NumPy controller or TorchScript, as ``ddpg-jax export``);
- building blocks: ``make_agent``, ``make_buffer``, ``make_noise``, ``make_train_step``
  (the fused step from those parts), ``train_step_for`` (all four from a config),
  ``host_transition`` (an environment step as the step's numpy input), ``EnvTransition``,
  ``make_env``, ``step_env``.
"""

from ddpg_jax.lazy import lazy_exports

__version__ = "0.1.0"

_EXPORTS = {
    "Config": "ddpg_jax.config",
    "train": "ddpg_jax.loop",
    "TrainingDiverged": "ddpg_jax.errors",
    "TrainingInterrupted": "ddpg_jax.errors",
    "load_run": "ddpg_jax.run",
    "evaluate": "ddpg_jax.evaluation",
    "evaluate_run": "ddpg_jax.run_evaluation",
    "render_video": "ddpg_jax.evaluation",
    "plot_runs": "ddpg_jax.plotting",
    "export_run": "ddpg_jax.export",
    "make_agent": "ddpg_jax.agent",
    "make_buffer": "ddpg_jax.replay",
    "make_noise": "ddpg_jax.noise",
    "make_train_step": "ddpg_jax.train_step",
    "train_step_for": "ddpg_jax.train_step",
    "host_transition": "ddpg_jax.train_step",
    "EnvTransition": "ddpg_jax.train_step",
    "TrainState": "ddpg_jax.train_step",
    "make_env": "ddpg_jax.envs",
    "step_env": "ddpg_jax.envs",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
