"""Parity of the JAX agent with the PyTorch reference, number for number.

Two comparisons, both from one shared initial state (the JAX initialisation, converted
into the torch reference with ``torch_ref.convert``):

- ``compare_updates``: both replay buffers (uniform or prioritized, one- or n-step, as
  the config says) hold the same transitions of ``config.env_id`` under random actions,
  and both implementations update on the same slots. After 0, 1 and N updates it
  compares the actor's and critic's outputs, the (weighted) losses, TD targets and TD
  errors of that update, the batch's n-step returns and bootstrap factors, the
  importance weights and the priorities after the priority update, every parameter,
  every target parameter, and the Adam moments and counts.
- ``compare_training``: a whole training run. The JAX fused step (``record_draws=True``)
  records every random number it uses (batch slots, the noise's standard normals,
  warm-up uniforms); the torch training loop replays exactly those, so the two runs can be
  compared episode by episode, and their final priorities too.

A difference is measured per array, with the torch reference ``b`` as the scale::

    abs = max|a - b|        rel = max|a - b| / max(max|b|, tiny)

``tiny`` is the dtype's smallest normal number (so two zero arrays have rel 0). This is
the largest error against the size of the whole array, not an elementwise ratio, so
entries near zero do not blow it up.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.agent import AgentState
from ddpg_jax.config import Config
from ddpg_jax.envs import make_env, scale_action
from ddpg_jax.replay import nstep
from ddpg_jax.replay.prioritized import stratified_uniforms
from ddpg_jax.replay.ring import Transition
from ddpg_jax.replay.sum_tree import make_sum_tree
from ddpg_jax.train_step import Draws, make_train_step

DTYPES = ("float32", "float64")

TOLERANCES: dict[str, dict[str, float]] = {
    # max rel allowed: the outputs of the shared initial state, after one update,
    # after N updates, and of per-episode returns in a training run. Training amplifies
    # rounding: a float32 run of 2 000 steps drifts to ~2e-3 by its tenth episode, so its
    # bound is a loose sanity check; float64 is the run that is compared in earnest.
    "float32": {"forward": 1e-6, "one": 1e-5, "many": 1e-4, "episode": 1e-2},
    "float64": {"forward": 1e-12, "one": 1e-12, "many": 1e-10, "episode": 1e-3},
}

# The share of prioritized draws that may land on another slot in torch than in JAX.
# The torch reference searches one cumulative sum, JAX a sum tree: their partial sums
# round differently, so a target within rounding of a boundary between two slots can go
# either way. In float64 that takes a target within ~1e-16 of a boundary (none in the
# tests); in float32, within ~1e-7 relative of the total.
SLOT_MISMATCH_SHARE = {"float32": 1e-3, "float64": 0.0}

RELATIVE = "rel = max|jax - torch| / max(max|torch|, tiny)"


class ParityError(RuntimeError):
    """The two implementations disagree on what happens (not only by how much)."""


def _torch_ref():
    try:
        import torch

        from ddpg_jax import torch_ref
        from ddpg_jax.torch_ref import convert
    except ImportError as e:
        raise ValueError(f"parity needs PyTorch ({e}); install it with `pip install torch==2.13.0`") from None
    return torch, torch_ref, convert


@contextlib.contextmanager
def _precision(dtype: str) -> Iterator[tuple[Any, Any]]:
    """Yields ``(jax dtype, torch dtype)``; float64 turns on ``jax_enable_x64`` for the
    block only, and torch runs on one thread (small matmuls on a busy CPU are far slower
    with more)."""
    if dtype not in DTYPES:
        raise ValueError(f"dtype={dtype!r} is invalid; allowed: {', '.join(DTYPES)}")
    torch, _, _ = _torch_ref()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with jax.enable_x64(dtype == "float64"):
            yield jnp.dtype(dtype), getattr(torch, dtype)
    finally:
        torch.set_num_threads(threads)


def difference(a: Any, b: Any) -> tuple[float, float]:
    """``(max|a - b|, max|a - b| / max(max|b|, tiny))`` of two arrays of one shape; ``b`` is
    the reference."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ParityError(f"shapes differ: {a.shape} (JAX) vs {b.shape} (torch)")
    if a.size == 0:
        return 0.0, 0.0
    err = float(np.max(np.abs(a - b)))
    if not math.isfinite(err):
        return math.inf, math.inf
    scale = max(float(np.max(np.abs(b))), float(np.finfo(np.float64).tiny))
    return err, err / scale


def flatten_state(state: AgentState) -> dict[str, np.ndarray]:
    """Every array of an agent state under a readable name (``actor.fc1.kernel``,
    ``critic_target.fc2.bias``, ``actor_adam.nu.fc1.kernel``, ``critic_adam.count``, ...)."""
    out: dict[str, np.ndarray] = {}

    def add(prefix: str, params) -> None:
        for layer in sorted(params, key=lambda name: int(name.removeprefix("fc"))):
            for leaf in ("kernel", "bias"):
                out[f"{prefix}.{layer}.{leaf}"] = np.array(params[layer][leaf])

    for prefix, params in (("actor", state.actor_params), ("critic", state.critic_params),
                           ("actor_target", state.actor_target),
                           ("critic_target", state.critic_target)):
        add(prefix, params)
    for prefix, opt_state in (("actor_adam", state.actor_opt), ("critic_adam", state.critic_opt)):
        adam = opt_state[0]
        out[f"{prefix}.count"] = np.array(adam.count)
        add(f"{prefix}.mu", adam.mu)
        add(f"{prefix}.nu", adam.nu)
    out["updates"] = np.array(state.step)
    return out


@dataclasses.dataclass
class Row:
    """One compared quantity: ``stages[k] = (abs, rel)`` after ``k`` updates."""

    name: str
    stages: dict[int, tuple[float, float]]


@dataclasses.dataclass
class UpdateParity:
    """The result of ``compare_updates``."""

    dtype: str
    steps: int
    tolerances: dict[int, float]  # stage -> max rel allowed
    rows: list[Row]
    replay: str = "uniform replay"
    # Prioritized replay: slots drawn, and how many the torch reference's own draw (from
    # the same uniforms, by cumulative sum) put elsewhere than the JAX sum tree did.
    draws: int = 0
    slot_mismatches: int = 0

    def worst(self, stage: int) -> float:
        return max((r.stages[stage][1] for r in self.rows if stage in r.stages), default=0.0)

    @property
    def allowed_mismatches(self) -> int:
        return math.floor(SLOT_MISMATCH_SHARE[self.dtype] * self.draws)

    @property
    def ok(self) -> bool:
        return (all(self.worst(k) <= tol for k, tol in self.tolerances.items())
                and self.slot_mismatches <= self.allowed_mismatches)

    def to_dict(self) -> dict[str, Any]:
        return {
            "dtype": self.dtype, "steps": self.steps, "ok": self.ok, "relative": RELATIVE,
            "replay": self.replay, "draws": self.draws, "slot_mismatches": self.slot_mismatches,
            "allowed_slot_mismatches": self.allowed_mismatches,
            "tolerances": {str(k): v for k, v in self.tolerances.items()},
            "worst_rel": {str(k): self.worst(k) for k in self.tolerances},
            "rows": {r.name: {str(k): {"abs": a, "rel": e} for k, (a, e) in r.stages.items()}
                     for r in self.rows},
        }


def collect_transitions(config: Config, count: int, seed: int) -> dict[str, np.ndarray]:
    """``count`` transitions of ``config.env_id`` under uniform random actions.

    ``done`` follows ``config.bootstrap_on_truncation`` as in training (1: no bootstrap);
    ``episode_end`` is 1 on every episode's last step, terminated or truncated.
    """
    env, spec = make_env(config.env_id)
    rng = np.random.default_rng(seed)
    keys = ("obs", "action", "reward", "next_obs", "done", "episode_end")
    data: dict[str, list] = {k: [] for k in keys}
    obs, _ = env.reset(seed=config.seed)
    for _ in range(count):
        action = rng.uniform(-1.0, 1.0, spec.act_dim).astype(np.float32)
        next_obs, reward, terminated, truncated, _ = env.step(
            scale_action(action, spec.action_low, spec.action_high))
        done = terminated or (truncated and not config.bootstrap_on_truncation)
        values = (obs, action, reward, next_obs, float(done), float(terminated or truncated))
        for k, v in zip(keys, values, strict=True):
            data[k].append(v)
        obs = env.reset()[0] if terminated or truncated else next_obs
    env.close()
    return {k: np.asarray(v, np.float64) for k, v in data.items()}


def _fill_buffers(buffer, ref, data: dict[str, np.ndarray], jdtype):
    """Writes ``data`` into the JAX buffer (returns its state) and the torch one."""
    transitions = Transition(
        obs=jnp.asarray(data["obs"], jdtype), action=jnp.asarray(data["action"], jdtype),
        reward=jnp.asarray(data["reward"], jdtype), next_obs=jnp.asarray(data["next_obs"], jdtype),
        terminated=jnp.asarray(data["done"], jdtype), episode_end=jnp.asarray(data["episode_end"], jdtype))

    @jax.jit
    def add_all(xs):
        example = jax.tree.map(lambda x: x[0], xs)
        return jax.lax.scan(lambda s, x: (buffer.add(s, x), None), buffer.init(example), xs)[0]

    for i in range(len(data["reward"])):
        ref.push(data["obs"][i], data["action"][i], data["reward"][i], data["next_obs"][i],
                 data["done"][i], episode_end=bool(data["episode_end"][i]))
    return add_all(transitions)


def compare_updates(config: Config, steps: int = 500, dtype: str = "float32") -> UpdateParity:
    """Runs ``steps`` updates of both implementations, each on the batch its own replay
    buffer gives, and compares them after 0, 1 and ``steps`` updates.

    Both buffers (``config.buffer``, ``config.n_step``) are filled with the same
    transitions (``config.env_id`` under random actions, ``max(1000, batch_size)`` of them,
    so a ``buffer_size`` below that wraps). Each update the JAX train step's ``learn``
    samples a batch; the torch reference reads the same slots (the uniform draws come
    from JAX's key); with prioritized replay it also draws its own slots from the same
    stratification uniforms, and the two draws must agree (``slot_mismatches``). Then
    both weigh, update, and (prioritized) set the new priorities. With prioritized
    replay, both first set every item's priority from their own TD errors under the
    initial networks (compared at stage 0), so that the first update is already
    weighted. Compared: the outputs on a probe set, the losses, TD targets and TD
    errors, the batch's n-step returns and bootstrap factors, the importance weights,
    every parameter, target and Adam moment, and all ``p^α`` after the priority update.

    Args:
      config: the run's config (sizes, learning rates, γ, τ, batch size, replay, seed).
      steps: number of updates (>= 1).
      dtype: ``"float32"`` or ``"float64"`` (JAX with ``jax_enable_x64``, torch.float64).

    Raises:
      ValueError: bad ``steps`` or ``dtype``, or torch is not installed.
      ParityError: the torch buffer holds no ready item at a slot JAX sampled.
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps={steps!r} is invalid; allowed: an integer >= 1")
    torch, torch_ref, convert = _torch_ref()
    with _precision(dtype) as (jdtype, tdtype):
        data = collect_transitions(config, max(1000, config.batch_size), config.seed)
        obs_dim, act_dim = data["obs"].shape[1], data["action"].shape[1]
        ts = make_train_step(config, obs_dim, act_dim, jdtype)
        nets, buffer = ts.agent.networks, ts.buffer
        jax_state = jax.jit(ts.agent.init)(jax.random.PRNGKey(config.seed))
        ref = torch_ref.DDPG(config, obs_dim, act_dim, tdtype)
        convert.load_agent_state(ref, jax_state)
        buffer_state = _fill_buffers(buffer, ref.replay_buffer, data, jdtype)
        if int(buffer.num_ready(buffer_state)) != ref.replay_buffer.num_ready():
            raise ParityError(f"ready items: {int(buffer.num_ready(buffer_state))} (JAX) vs "
                              f"{ref.replay_buffer.num_ready()} (torch)")
        if buffer.prioritized:
            buffer_state, jax_td, torch_td = _prime_priorities(config, ts, jax_state, buffer_state, ref)

        @jax.jit
        def learn(key, agent_state: AgentState, buffer_state):
            """The train step's update, its TD targets, and the priority update."""
            new_state, info, sample, priorities = ts.learn(key, agent_state, buffer_state)
            exp = sample.experience  # the targets under the networks before the update
            next_q = nets.critic(agent_state.critic_target, exp.next_obs,
                                 nets.actor(agent_state.actor_target, exp.next_obs))
            buffer_state = buffer.set_priorities(buffer_state, sample.indices, priorities)
            return new_state, buffer_state, info, sample, exp.reward + exp.discount * next_q

        @jax.jit
        def probe(state: AgentState, obs, action):
            return nets.actor(state.actor_params, obs), nets.critic(state.critic_params, obs, action)

        probe_obs = jnp.asarray(data["obs"], jdtype)
        probe_action = jnp.asarray(data["action"], jdtype)
        t_probe_obs = torch.from_numpy(data["obs"]).to(tdtype)
        t_probe_action = torch.from_numpy(data["action"]).to(tdtype)
        rows: dict[str, Row] = {}

        def record(stage: int, name: str, a, b) -> None:
            rows.setdefault(name, Row(name, {})).stages[stage] = difference(a, b)

        def snapshot(stage: int) -> None:
            actor, critic = probe(jax_state, probe_obs, probe_action)
            with torch.no_grad():
                record(stage, "actor(s)", actor, ref.actor(t_probe_obs))
                record(stage, "critic(s, a)", critic, ref.critic(t_probe_obs, t_probe_action)[:, 0])
            if buffer.prioritized:
                record(stage, "priorities p^a", _powered_priorities(buffer, buffer_state, jdtype),
                       ref.replay_buffer.powered())
            theirs = flatten_state(convert.agent_state_from_torch(ref))
            for name, value in flatten_state(jax_state).items():
                record(stage, name, value, theirs[name])

        snapshot(0)
        if buffer.prioritized:
            record(0, "td_error", jax_td, torch_td)
        base_key = jax.random.PRNGKey(config.seed + 1)
        mismatches = 0
        for k in range(1, steps + 1):
            key = jax.random.fold_in(base_key, k)
            jax_state, buffer_state, info, sample, y = learn(key, jax_state, buffer_state)
            slots = torch.from_numpy(np.asarray(sample.indices).astype(np.int64))
            if not ref.replay_buffer.is_ready(slots):
                raise ParityError(f"update {k}: JAX sampled a slot that the torch buffer holds no ready item in")
            if buffer.prioritized:
                u = stratified_uniforms(key, config.batch_size, jdtype)
                own = ref.replay_buffer.find(torch.from_numpy(np.array(u)))
                mismatches += int((own != slots).sum())
            torch_info = ref.learn(slots)
            if k not in (1, steps):
                continue
            batch = ref.replay_buffer.sample(slots)  # learn changes priorities only
            gamma_n = ref.gamma if batch.gamma_n is None else batch.gamma_n[:, 0]
            record(k, "batch reward", sample.experience.reward, batch.reward[:, 0])
            record(k, "batch discount", sample.experience.discount, (1 - batch.done[:, 0]) * gamma_n)
            if buffer.prioritized:
                record(k, "weights", sample.weights, torch_info["weights"])
            record(k, "critic_loss", info.critic_loss, torch_info["critic_loss"])
            record(k, "actor_loss", info.actor_loss, torch_info["actor_loss"])
            record(k, "td_target", y, torch_info["target_q"][:, 0])
            record(k, "td_error", info.td_error, torch_info["td_error"][:, 0])
            snapshot(k)

    tol = TOLERANCES[dtype]
    tolerances = {0: tol["forward"], 1: tol["one"]}
    if steps > 1:
        tolerances[steps] = tol["many"]
    draws = steps * config.batch_size if buffer.prioritized else 0
    return UpdateParity(dtype, steps, tolerances, list(rows.values()), _describe(config), draws, mismatches)


def _prime_priorities(config: Config, ts, agent_state: AgentState, buffer_state, ref):
    """Sets every ready item's priority to ``|δ| + per_eps`` under the initial networks,
    in both buffers, each from its own TD errors, so that the first compared update
    already draws and weighs by unequal priorities (fresh items all share the maximum).

    Returns:
      ``(buffer_state, jax δ [R], torch δ [R])`` over the ready slots in ascending order.
    """
    torch, _, _ = _torch_ref()
    nets, buffer = ts.agent.networks, ts.buffer
    # Torch's ready slots; the JAX buffer has as many (checked by the caller), and the
    # same ones (tests/test_torch_replay.py).
    slots = torch.nonzero(ref.replay_buffer.ready).flatten()

    @jax.jit
    def prime(agent_state: AgentState, buffer_state, slots):
        ring = buffer_state.ring
        exp = nstep.assemble(ring.data, slots, ring.insert_pos, ring.size, buffer.n_step, config.gamma)
        next_q = nets.critic(agent_state.critic_target, exp.next_obs,
                             nets.actor(agent_state.actor_target, exp.next_obs))
        td = exp.reward + exp.discount * next_q - nets.critic(agent_state.critic_params, exp.obs, exp.action)
        return buffer.set_priorities(buffer_state, slots, jnp.abs(td) + config.per_eps), td

    buffer_state, jax_td = prime(agent_state, buffer_state, jnp.asarray(slots.numpy(), jnp.int32))
    return buffer_state, jax_td, prime_torch_priorities(ref, config.per_eps)


def prime_torch_priorities(ref, per_eps: float):
    """The torch half of ``_prime_priorities``: sets every ready item of ``ref``'s
    prioritized buffer to ``|δ| + per_eps`` under its current networks; returns ``δ [R]``
    over the ready slots in ascending order."""
    torch, _, _ = _torch_ref()
    buffer = ref.replay_buffer
    slots = torch.nonzero(buffer.ready).flatten()
    batch = buffer.sample(slots)
    with torch.no_grad():
        next_q = ref.critic_target(batch.next_state, ref.actor_target(batch.next_state))
        target = batch.reward + (1 - batch.done) * batch.gamma_n * next_q
        td = (target - ref.critic(batch.state, batch.action))[:, 0]
    buffer.update_priorities(slots, td.abs() + per_eps)
    return td


def _powered_priorities(buffer, buffer_state, dtype) -> np.ndarray:
    """Every slot's ``p^α`` (the sum tree's leaves) of a prioritized JAX buffer."""
    leaves = make_sum_tree(buffer.capacity, dtype=dtype).leaves  # the buffer's default fanout
    return np.array(leaves(buffer_state.tree))


def _describe(config: Config) -> str:
    replay = f"{config.buffer} replay"
    if config.buffer == "prioritized":
        replay += f" (alpha {config.per_alpha}, beta0 {config.per_beta0})"
    return replay + (f", {config.n_step}-step returns" if config.n_step > 1 else "")


class _ReplayedDraws:
    """The torch loop's ``Draws``: the ones the JAX step recorded, step by step."""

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


def _run_jax_recorded(config: Config, steps: int, dtype):
    """The JAX host loop's protocol (as in ``loop.train``, without evaluations or files),
    with a step that records its draws.

    Returns:
      ``(spec, initial, final, returns, draws)``: the environment's ``EnvSpec``, the
      initial ``AgentState`` (a numpy copy), the final one flattened by ``flatten_state``
      (with prioritized replay, plus every slot's ``p^α``), the episode returns, and one
      ``Draws`` per action picked (index ``t``: the action after ``t`` steps).
    """
    env, spec = make_env(config.env_id)
    ts = make_train_step(config, spec.obs_dim, spec.act_dim, dtype, record_draws=True)
    step_fn = jax.jit(ts.step, donate_argnums=0)
    # jit even what runs once: one compilation is cheaper than one per eager op.
    state = jax.jit(ts.init)(jax.random.PRNGKey(config.seed))
    initial = jax.tree.map(np.array, state.agent)  # a copy: the state is donated below

    obs, _ = env.reset(seed=config.seed)
    env.action_space.seed(config.seed)
    state, action, draws = jax.jit(ts.first_action)(state, obs)
    recorded = [draws]
    returns, episode_return = [], 0.0
    for _ in range(steps):
        a = np.asarray(action)
        next_obs, reward, terminated, truncated, _ = env.step(
            scale_action(a, spec.action_low, spec.action_high))
        episode_return += float(reward)
        policy_obs = env.reset()[0] if terminated or truncated else next_obs
        packed = ts.pack(obs, a, reward, next_obs, terminated, truncated, policy_obs)
        state, action, _, draws = step_fn(state, packed)
        recorded.append(draws)
        obs = policy_obs
        if terminated or truncated:
            returns.append(episode_return)
            episode_return = 0.0
    env.close()
    final = flatten_state(jax.tree.map(np.array, state.agent))
    if ts.buffer.prioritized:
        final["priorities p^a"] = _powered_priorities(ts.buffer, state.buffer, dtype)
    return spec, initial, final, returns, [Draws(*map(np.array, d)) for d in jax.device_get(recorded)]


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
    torch, torch_ref, convert = _torch_ref()
    with _precision(dtype) as (jdtype, tdtype):
        spec, initial, final, jax_returns, recorded = _run_jax_recorded(config, steps, jdtype)
        ref = torch_ref.DDPG(config, spec.obs_dim, spec.act_dim, tdtype)
        convert.load_agent_state(ref, initial)
        draws = _ReplayedDraws(recorded, tdtype)
        tolerance = TOLERANCES[dtype]["episode"]
        try:
            result = torch_ref.train(config, steps=steps, dtype=tdtype, agent=ref, draws=draws)
        except ParityError as e:
            return TrainingParity(dtype, steps, tolerance, jax_returns, [], [], str(e))
        jax_updates = [t for t, d in enumerate(recorded) if d.indices[0] >= 0]
        error = None
        if jax_updates != draws.updates:
            error = (f"the JAX step updated at {len(jax_updates)} environment steps, the torch "
                     f"loop at {len(draws.updates)}")
        theirs = flatten_state(convert.agent_state_from_torch(result.agent))
        if "priorities p^a" in final:
            theirs["priorities p^a"] = result.agent.replay_buffer.powered().numpy()
        params = [Row(name, {steps: difference(value, theirs[name])}) for name, value in final.items()]
    return TrainingParity(dtype, steps, tolerance, jax_returns, result.episode_returns, params, error)


@dataclasses.dataclass
class ParityReport:
    """What ``ddpg-jax parity`` prints: the update comparison and, optionally, a run."""

    updates: UpdateParity
    training: TrainingParity | None = None

    @property
    def ok(self) -> bool:
        return self.updates.ok and (self.training is None or self.training.ok)

    def to_dict(self) -> dict[str, Any]:
        out = {"ok": self.ok, "updates": self.updates.to_dict()}
        if self.training is not None:
            out["training"] = self.training.to_dict()
        return out


def run_parity(config: Config, steps: int = 500, dtype: str = "float32", run_steps: int = 0) -> ParityReport:
    """``compare_updates``, then (if ``run_steps`` > 0) ``compare_training`` of that many
    environment steps, both in ``dtype``."""
    if not isinstance(run_steps, int) or run_steps < 0:
        raise ValueError(f"run_steps={run_steps!r} is invalid; allowed: an integer >= 0")
    updates = compare_updates(config, steps, dtype)
    training = compare_training(config, run_steps, dtype) if run_steps else None
    return ParityReport(updates, training)


def _fmt(x: float) -> str:
    return f"{x:9.2e}"


def format_updates(report: UpdateParity) -> str:
    """The update comparison as a text table; ``!`` marks a broken tolerance."""
    stages = list(report.tolerances)
    width = max(len(r.name) for r in report.rows)
    head = f"{'quantity':<{width}}" + "".join(f"  {'after ' + str(k):^21}" for k in stages)
    sub = " " * width + "".join(f"  {'abs':>9} {'rel':>9}  " for _ in stages)
    lines = [f"JAX vs the torch reference, {report.dtype}, {report.replay}, {report.steps} updates "
             f"on the same slots; {RELATIVE}", head, sub]
    for r in report.rows:
        cells = []
        for k in stages:
            if k not in r.stages:
                cells.append(f"  {'-':>9} {'-':>9}  ")
                continue
            a, e = r.stages[k]
            cells.append(f"  {_fmt(a)} {_fmt(e)}{'!' if e > report.tolerances[k] else ' '} ")
        lines.append(f"{r.name:<{width}}" + "".join(cells))
    lines.append(f"{'max rel':<{width}}" + "".join(f"  {'':>9} {_fmt(report.worst(k))}  " for k in stages))
    lines.append(f"{'tolerance':<{width}}" + "".join(f"  {'':>9} {_fmt(report.tolerances[k])}  " for k in stages))
    if report.draws:
        lines.append(f"prioritized draws: {report.slot_mismatches} of {report.draws} slots differ between the "
                     f"JAX sum tree and the torch cumulative sum (allowed {report.allowed_mismatches})")
    lines.append("updates: " + ("ok" if report.ok else "TOLERANCE BROKEN (marked !)"))
    return "\n".join(lines)


def format_training(report: TrainingParity) -> str:
    """The training-run comparison, episode by episode."""
    lines = [f"training run of {report.steps} environment steps, {report.dtype}, shared draws; "
             f"per-episode return, rel = |jax - torch| / |torch|",
             f"{'episode':>7}  {'jax':>14}  {'torch':>14}  {'rel':>9}"]
    for i, (a, b, e) in enumerate(zip(report.jax_returns, report.torch_returns, report.episode_rel,
                                      strict=False)):
        lines.append(f"{i + 1:>7}  {a:14.6f}  {b:14.6f}  {_fmt(e)}{'!' if e > report.tolerance else ''}")
    if len(report.jax_returns) != len(report.torch_returns):
        lines.append(f"episodes: {len(report.jax_returns)} (JAX) vs {len(report.torch_returns)} (torch)")
    if report.params:
        worst = max(report.params, key=lambda r: r.stages[report.steps][1])
        lines.append(f"final state: max rel {_fmt(worst.stages[report.steps][1])} ({worst.name})")
    if report.error:
        lines.append(f"error: {report.error}")
    lines.append(f"max rel {_fmt(max(report.episode_rel, default=0.0))}, tolerance "
                 f"{_fmt(report.tolerance)}; training run: " + ("ok" if report.ok else "TOLERANCE BROKEN"))
    return "\n".join(lines)


def format_report(report: ParityReport) -> str:
    parts = [format_updates(report.updates)]
    if report.training is not None:
        parts.append(format_training(report.training))
    return "\n\n".join(parts)
