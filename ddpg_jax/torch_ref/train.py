"""The tutorial's training loop, with the same semantics as the JAX host loop.

One environment step at a time: pick ``clip(μ(s) + noise, -1, 1)`` (or a uniform
action during ``warmup_steps``), scale it to the environment's ``action_space`` and step
(``envs.step_env``, the host loop's own protocol), store the unscaled action, and update once the buffer holds ``learning_starts``
ready items (``DDPG.learn``: with prioritized replay, weighted, and followed by the
priority update). ``done`` is ``terminated``, or the tutorial's ``terminated or
truncated`` when ``bootstrap_on_truncation`` is off; n-step windows end at every
episode end. The noise is reset at every episode start, and
only the first ``env.reset`` is seeded.

Every random number comes from a ``Draws`` source: by default a ``torch.Generator``
seeded from ``config.seed``; in the training-run parity, the draws the JAX step used.
"""

from __future__ import annotations

import time
from typing import NamedTuple, Protocol

import numpy as np
import torch

from ddpg_jax.config import Config
from ddpg_jax.envs import make_env, step_env
from ddpg_jax.torch_ref.ddpg import DDPG


class Draws(Protocol):
    """Where a run takes its random numbers from, step by step."""

    def exploration(self, step: int, action_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(normal, uniform)``, each ``[action_dim]``, for the action picked after ``step``
        environment steps: N(0, 1) for the noise, U[-1, 1) for a warm-up action."""
        ...

    def indices(self, step: int, buffer, batch_size: int) -> torch.Tensor:
        """``[batch_size]`` slots of ``buffer`` (ready items, drawn as the buffer draws:
        uniform, or stratified by priority) for the update at ``step``."""
        ...

    def target_noise(self, step: int, shape: tuple[int, int]) -> torch.Tensor:
        """``shape = [batch_size, action_dim]`` N(0, 1) under the target policy smoothing
        of the update at ``step`` (asked for only where the config smooths)."""
        ...


class TorchDraws:
    """The reference's own draws: one ``torch.Generator`` seeded from the run's seed."""

    def __init__(self, seed: int, dtype: torch.dtype = torch.float32):
        # A stream apart from the one that initialised the weights (torch.manual_seed(seed)).
        derived = int(np.random.SeedSequence([seed, 1]).generate_state(1)[0])
        self.generator = torch.Generator().manual_seed(derived)
        self.dtype = dtype

    def exploration(self, step: int, action_dim: int) -> tuple[torch.Tensor, torch.Tensor]:
        normal = torch.randn(action_dim, generator=self.generator, dtype=self.dtype)
        uniform = torch.rand(action_dim, generator=self.generator, dtype=self.dtype) * 2 - 1
        return normal, uniform

    def indices(self, step: int, buffer, batch_size: int) -> torch.Tensor:
        return buffer.draw(self.generator, batch_size)

    def target_noise(self, step: int, shape: tuple[int, int]) -> torch.Tensor:
        return torch.randn(shape, generator=self.generator, dtype=self.dtype)


class TrainResult(NamedTuple):
    """``episode_returns`` of the finished episodes, in order; ``steps_per_second`` of the
    loop; the trained ``agent``; the last update's ``losses`` (None if none ran)."""

    episode_returns: list[float]
    steps_per_second: float
    agent: DDPG
    losses: dict[str, torch.Tensor] | None


def train(
    config: Config,
    *,
    steps: int | None = None,
    dtype: torch.dtype = torch.float32,
    agent: DDPG | None = None,
    draws: Draws | None = None,
    threads: int | None = None,
) -> TrainResult:
    """Trains the reference DDPG on ``config.env_id`` (no evaluations, no files).

    Args:
      config: the run's config.
      steps: environment steps (default ``config.total_steps``).
      dtype: ``torch.float32`` or ``torch.float64``.
      agent: start from this agent (default: a fresh ``DDPG(config, ...)``).
      draws: the source of random numbers (default: ``TorchDraws(config.seed)``).
      threads: torch's intra-op threads during the run (default: leave as is).

    Returns:
      A ``TrainResult``.
    """
    steps = config.total_steps if steps is None else steps
    env, spec = make_env(config.env_id)
    action_dim = spec.act_dim
    agent = DDPG(config, spec.obs_dim, action_dim, dtype) if agent is None else agent
    draws = TorchDraws(config.seed, agent.dtype) if draws is None else draws
    buffer = agent.replay_buffer

    def choose_action(state: np.ndarray, step: int) -> torch.Tensor:
        normal, uniform = draws.exploration(step, action_dim)
        noise = agent.noise.sample(normal)  # the process advances in warm-up too
        if config.noise_decay_steps:  # linearly down to noise_final_fraction of its size
            left = min(max(1.0 - step / config.noise_decay_steps, 0.0), 1.0)
            noise = noise * (config.noise_final_fraction + (1.0 - config.noise_final_fraction) * left)
        if step < config.warmup_steps:
            return uniform
        return torch.clamp(agent.act(state) + noise, -1.0, 1.0)

    previous_threads = torch.get_num_threads()
    if threads is not None:
        torch.set_num_threads(threads)
    try:
        episode_returns, episode_return, losses = [], 0.0, None
        start = time.perf_counter()
        state, _ = env.reset(seed=config.seed)
        env.action_space.seed(config.seed)
        agent.noise.reset()
        action = choose_action(state, 0)
        for t in range(1, steps + 1):
            a = action.numpy()
            out = step_env(env, spec, a)  # scales the action; resets at an episode end
            episode_return += out.reward
            # A time limit is not the end of the task: by default, bootstrap through it.
            done = out.terminated or (out.truncated and not config.bootstrap_on_truncation)
            buffer.push(state, a, out.reward, out.next_obs, done, episode_end=out.done)
            if buffer.can_sample(config.learning_starts):
                indices = draws.indices(t, buffer, config.batch_size)
                target_noise = (draws.target_noise(t, (config.batch_size, action_dim))
                                if config.target_policy_noise else None)
                losses = agent.learn(indices, target_noise)
            if out.done:
                episode_returns.append(episode_return)
                episode_return = 0.0
                agent.noise.reset()
            state = out.policy_obs
            action = choose_action(state, t)
        seconds = time.perf_counter() - start
    finally:
        torch.set_num_threads(previous_threads)
        env.close()
    return TrainResult(episode_returns, steps / seconds, agent, losses)


def benchmark_steps_per_second(config: Config, threads: int | None = 1) -> float:
    """Env steps/s of ``train(config)`` (float32, ``config.total_steps`` steps), for
    ``experiments/bench/train_speed.py``.

    ``threads`` defaults to one torch thread: on a machine shared with other work,
    torch's default of one thread per core oversubscribes the cores and makes a small
    update many times slower. ``None`` keeps torch's setting.
    """
    return train(config, threads=threads).steps_per_second
