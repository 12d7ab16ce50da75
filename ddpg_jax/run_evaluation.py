"""``evaluate_run``: a run directory's checkpoint evaluated deterministically in Gymnasium,
as ``ddpg-jax evaluate`` prints it. It only reads the run directory."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from ddpg_jax.config import MAX_EVAL_EPISODES, UINT32_MAX


def evaluate_run(run_dir: str | Path, *, checkpoint: str | Path | None = None,
                 episodes: int | None = None, eval_seed: int | None = None,
                 video: str | Path | None = None, progress: bool | None = None,
                 save_transitions: str | Path | None = None) -> dict[str, Any]:
    """Evaluates the policy of one of the run's checkpoints.

    Args:
      run_dir: a run directory written by ``train`` (either loop).
      checkpoint: the checkpoint to evaluate (default: the run's newest).
      episodes: how many episodes (default: the run's ``eval_episodes``).
      eval_seed: episode i starts from ``reset(seed=eval_seed + i)`` (default: the run's).
      video: also render one episode to this ``.gif`` or ``.mp4`` (checked before the work).
      progress: a progress bar on stderr (None: when stderr is a terminal).
      save_transitions: also write the episodes' transitions to this ``.npz``
        (``demos.save_demos``; ``train --demos`` reads it), checked before the work.

    Returns:
      ``{"env_id", "checkpoint", "step", "episodes", "eval_seed"}``, the metrics of
      ``evaluation.evaluate`` (``mean_return``, ``returns``, ...), and ``video`` and
      ``transitions`` (the file written) if asked for.

    Raises:
      ValueError: an argument out of range, an unwritable or unknown video path, a run
        directory or checkpoint that cannot be read (``errors.CheckpointError``; a
        checkpoint with non-finite parameters is ``errors.NonFiniteParameters``).
    """
    _check_range("episodes", episodes, 1, MAX_EVAL_EPISODES)
    _check_range("eval_seed", eval_seed, 0, UINT32_MAX)
    if video is not None:
        _check_video(Path(video))
    if save_transitions is not None:
        _check_transitions(Path(save_transitions))

    import jax

    from ddpg_jax import evaluation  # evaluation.evaluate looked up at call time
    from ddpg_jax.checkpoint import checkpoint_path
    from ddpg_jax.console import Progress
    from ddpg_jax.envs import make_env
    from ddpg_jax.resources import check_eval_resources
    from ddpg_jax.run import load_run
    from ddpg_jax.run.rundir import CHECKPOINT_DIR

    config, ts, state = load_run(run_dir, checkpoint)
    step = int(state.env_steps)
    checkpoint = checkpoint or checkpoint_path(Path(run_dir) / CHECKPOINT_DIR, step)
    act = jax.jit(ts.agent.act)

    def policy(obs):
        return act(ts.agent.policy_of(state.agent), obs)

    episodes = episodes or config.eval_episodes
    seed = config.eval_seed if eval_seed is None else eval_seed
    env, spec = make_env(config.gym_id)
    env.close()
    check_eval_resources(episodes, spec)
    limit = env.spec.max_episode_steps if env.spec else None
    show = sys.stderr.isatty() if progress is None else progress
    bar = Progress(episodes * limit if limit else None, show, label="evaluate", fields=())
    try:
        metrics = evaluation.evaluate(policy, config.gym_id, episodes, seed, progress=bar.update,
                                      record=save_transitions is not None)
    finally:
        bar.stop()
    transitions = metrics.pop("transitions", None)
    result = {"env_id": config.env_id, "checkpoint": str(checkpoint), "step": step,
              "episodes": episodes, "eval_seed": seed, **metrics}
    if transitions is not None:
        from ddpg_jax.demos import save_demos

        result["transitions"] = str(save_demos(save_transitions, config.env_id, transitions))
    if video is not None:
        result["video"] = str(evaluation.render_video(policy, config.gym_id, video, seed=seed))
    return result


def _check_range(name: str, value: int | None, low: int, high: int) -> None:
    if value is not None and not low <= value <= high:
        raise ValueError(f"{name}={value!r} is invalid; allowed: an integer in [{low}, {high}]")


def _check_transitions(path: Path) -> None:
    """The transitions file's suffix and that it can be written, before the evaluation."""
    from ddpg_jax.atomic import check_writable

    if path.suffix.lower() != ".npz":
        raise ValueError(f"save_transitions={str(path)!r} has suffix {path.suffix!r}; allowed: '.npz'")
    check_writable(path)


def _check_video(path: Path) -> None:
    """The video's suffix and that its file can be written, before the evaluation runs."""
    from ddpg_jax.atomic import check_writable

    if path.suffix.lower() not in (".gif", ".mp4"):
        raise ValueError(f"video={str(path)!r} has suffix {path.suffix!r}; allowed: '.gif' or '.mp4'")
    check_writable(path)
