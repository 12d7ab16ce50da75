"""The training-run comparison: both implementations train on one stream of draws.

The JAX side is the host loop's protocol (``envs.step_env`` and the train step called
with ``host_transition``) without evaluations or files. Its step is wrapped here, not changed:
``recording_step`` re-derives, from the state's key, the standard normal under the
exploration noise and the warm-up uniform that the step drew (and the update's target
smoothing normal), and takes the slots it learned from out of ``StepInfo``. The torch loop replays exactly those draws
(``ReplayedDraws``), so the two runs can be compared episode by episode, and their final
states and priorities too.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import numpy as np

from ddpg_jax.agent import target_noise_normal
from ddpg_jax.config import Config
from ddpg_jax.envs import make_env, step_env
from ddpg_jax.parity.metrics import (
    TOLERANCES,
    ParityError,
    Row,
    difference,
    flatten_state,
    precision,
    torch_modules,
)
from ddpg_jax.parity.updates import powered_priorities
from ddpg_jax.train_step import (
    TrainStep,
    act_keys,
    first_action_keys,
    host_transition,
    step_keys,
    train_step_for,
    update_key,
)


class Draws(NamedTuple):
    """The random numbers one step used: ``indices: [B]`` int32, the sampled buffer slots
    (-1 where no update ran); ``normal: [act_dim]``, the standard normal behind the
    exploration noise; ``uniform: [act_dim]``, the warm-up action in [-1, 1);
    ``target_normal: [B, act_dim]``, the standard normal under the update's target policy
    smoothing (drawn by the update only where the config smooths)."""

    indices: Any
    normal: Any
    uniform: Any
    target_normal: Any = None


def _action_draws(ts: TrainStep, act_key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """What ``explore`` draws from ``act_key``: the noise's standard normal (as
    ``noise.sample`` draws it) and the warm-up uniform."""
    keys = act_keys(act_key)
    shape, dtype = (ts.agent.act_dim,), ts.agent.dtype
    return (jax.random.normal(keys.noise, shape, dtype),
            jax.random.uniform(keys.uniform, shape, dtype, -1.0, 1.0))


def recording_step(ts: TrainStep):
    """``(first_action, step)``: the train step's ``first_action(state, obs)`` and
    ``step(state, transition, policy_obs)``, each also returning its ``Draws``."""

    def first_action(state, obs):
        _, act_key = first_action_keys(state.key)
        state, action, info = ts.first_action(state, obs)
        no_update = jax.numpy.zeros((*info.indices.shape, ts.agent.act_dim), ts.agent.dtype)
        return state, action, Draws(info.indices, *_action_draws(ts, act_key), no_update)

    def step(state, transition, policy_obs):
        keys = step_keys(state.key)
        state, action, info = ts.step(state, transition, policy_obs)
        target_normal = target_noise_normal(update_key(keys.learn), (*info.indices.shape, ts.agent.act_dim),
                                            ts.agent.dtype)
        return state, action, Draws(info.indices, *_action_draws(ts, keys.act), target_normal)

    return first_action, step


class JaxRun(NamedTuple):
    """What ``run_jax_recorded`` returns: the environment's ``EnvSpec``, the initial
    ``AgentState`` (a numpy copy), the final one flattened by ``flatten_state`` (with
    prioritized replay, plus every slot's ``p^α``), the episode returns, and one
    ``Draws`` per action picked (index ``t``: the action after ``t`` steps)."""

    spec: Any
    initial: Any
    final: dict[str, np.ndarray]
    returns: list[float]
    draws: list[Draws]


def run_jax_recorded(config: Config, steps: int, dtype) -> JaxRun:
    """The JAX host loop's protocol for ``steps`` environment steps, recording the draws."""
    env, spec = make_env(config.env_id)
    ts = train_step_for(config, spec.obs_dim, spec.act_dim, dtype)
    first_action, step = recording_step(ts)
    step_fn = jax.jit(step, donate_argnums=0)
    state = jax.jit(ts.init)(jax.random.PRNGKey(config.seed))
    initial = jax.tree.map(np.array, state.agent)  # a copy: the state is donated below

    obs, _ = env.reset(seed=config.seed)
    env.action_space.seed(config.seed)
    state, action, draws = jax.jit(first_action)(state, obs)
    recorded = [draws]
    returns, episode_return = [], 0.0
    for _ in range(steps):
        a = np.asarray(action)
        out = step_env(env, spec, a)
        episode_return += out.reward
        transition = host_transition(obs, a, out.reward, out.next_obs, out.terminated,
                                     out.truncated, dtype)
        state, action, draws = step_fn(state, transition, np.asarray(out.policy_obs, dtype))
        recorded.append(draws)
        obs = out.policy_obs
        if out.done:
            returns.append(episode_return)
            episode_return = 0.0
    env.close()
    final = flatten_state(jax.tree.map(np.array, state.agent))
    if ts.buffer.prioritized:
        final["priorities p^a"] = powered_priorities(ts.buffer, state.buffer, dtype)
    return JaxRun(spec, initial, final, returns,
                  [Draws(*map(np.array, d)) for d in jax.device_get(recorded)])


class ReplayedDraws:
    """The torch loop's ``Draws`` source: the ones the JAX step recorded, step by step."""

    def __init__(self, recorded: list[Draws], dtype):
        import torch

        self.torch = torch
        self.recorded = recorded
        self.dtype = dtype
        self.updates: list[int] = []

    def exploration(self, step: int, action_dim: int):
        d = self.recorded[step]
        return (self.torch.from_numpy(d.normal).to(self.dtype),
                self.torch.from_numpy(d.uniform).to(self.dtype))

    def target_noise(self, step: int, shape: tuple[int, int]):
        return self.torch.from_numpy(self.recorded[step].target_normal).to(self.dtype)

    def indices(self, step: int, buffer, batch_size: int):
        idx = self.recorded[step].indices
        if idx[0] < 0:
            raise ParityError(f"at environment step {step} the torch loop updates and the JAX step does not")
        slots = self.torch.from_numpy(idx.astype(np.int64))
        if idx.shape != (batch_size,) or not buffer.is_ready(slots):
            raise ParityError(f"at environment step {step} the JAX step sampled slots "
                              f"{idx.min()}..{idx.max()}, not all of which hold a ready item in the torch "
                              f"buffer ({buffer.num_ready()} ready of {len(buffer)} stored)")
        self.updates.append(step)
        return slots


@dataclasses.dataclass
class TrainingParity:
    """The result of ``compare_training``."""

    dtype: str
    steps: int
    tolerance: float  # max rel of a per-episode return
    jax_returns: list[float]
    torch_returns: list[float]
    params: list[Row]  # the final networks, targets and Adam states (stage = steps)
    error: str | None = None

    @property
    def episode_rel(self) -> list[float]:
        return [difference(a, b)[1] for a, b in zip(self.jax_returns, self.torch_returns, strict=False)]

    @property
    def ok(self) -> bool:
        return (self.error is None and len(self.jax_returns) == len(self.torch_returns)
                and max(self.episode_rel, default=0.0) <= self.tolerance)

    def to_dict(self) -> dict[str, Any]:
        return {
            "dtype": self.dtype, "steps": self.steps, "ok": self.ok, "error": self.error,
            "tolerance": self.tolerance, "jax_returns": self.jax_returns,
            "torch_returns": self.torch_returns, "episode_rel": self.episode_rel,
            "final_params_worst_rel": max((r.stages[self.steps][1] for r in self.params), default=0.0),
        }


def compare_training(config: Config, steps: int | None = None, dtype: str = "float64") -> TrainingParity:
    """Trains both implementations for ``steps`` environment steps (default
    ``config.total_steps``) from one initial state on one stream of draws, and compares
    the per-episode returns and the final states (with prioritized replay, the final
    priorities too). The torch loop updates on the slots the JAX step sampled; each must
    hold a ready item in the torch buffer as well.

    Raises:
      ValueError: bad ``steps`` or ``dtype``, or torch is not installed.
    """
    steps = config.total_steps if steps is None else steps
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps={steps!r} is invalid; allowed: an integer >= 1")
    _, torch_ref, convert = torch_modules()
    with precision(dtype) as (jdtype, tdtype):
        run = run_jax_recorded(config, steps, jdtype)
        ref = torch_ref.DDPG(config, run.spec.obs_dim, run.spec.act_dim, tdtype)
        convert.load_agent_state(ref, run.initial)
        draws = ReplayedDraws(run.draws, tdtype)
        tolerance = TOLERANCES[dtype]["episode"]
        try:
            result = torch_ref.train(config, steps=steps, dtype=tdtype, agent=ref, draws=draws)
        except ParityError as e:
            return TrainingParity(dtype, steps, tolerance, run.returns, [], [], str(e))
        jax_updates = [t for t, d in enumerate(run.draws) if d.indices[0] >= 0]
        error = None
        if jax_updates != draws.updates:
            error = (f"the JAX step updated at {len(jax_updates)} environment steps, the torch "
                     f"loop at {len(draws.updates)}")
        theirs = flatten_state(convert.agent_state_from_torch(result.agent))
        if "priorities p^a" in run.final:
            theirs["priorities p^a"] = result.agent.replay_buffer.powered().numpy()
        params = [Row(name, {steps: difference(value, theirs[name])}) for name, value in run.final.items()]
    return TrainingParity(dtype, steps, tolerance, run.returns, result.episode_returns, params, error)
