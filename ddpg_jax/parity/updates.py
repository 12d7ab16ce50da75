"""The update comparison: both implementations update on the same slots of the same data.

Both replay buffers (uniform or prioritized, one- or n-step, as the config says) hold
the same transitions of ``config.env_id`` under random actions, and both implementations
start from one state (the JAX initialisation, converted into torch). After 0, 1 and N
updates ``compare_updates`` compares the actor's and critic's outputs, the (weighted)
losses, TD targets and TD errors of that update, the batch's n-step returns and
bootstrap factors, the importance weights and the priorities after the priority update,
every parameter, every target parameter, and the Adam moments and counts.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.agent import AgentState, target_noise_normal
from ddpg_jax.config import Config
from ddpg_jax.envs import make_env, step_env
from ddpg_jax.parity.metrics import (
    RELATIVE,
    SLOT_MISMATCH_SHARE,
    TOLERANCES,
    ParityError,
    Row,
    difference,
    flatten_state,
    precision,
    torch_modules,
)
from ddpg_jax.replay import Transition, nstep
from ddpg_jax.replay.prioritized import stratified_uniforms
from ddpg_jax.replay.sum_tree import make_sum_tree
from ddpg_jax.train_step import learn, train_step_for, update_key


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
    """``count`` transitions of ``config.env_id`` under uniform random actions, stepped
    with the host loop's ``envs.step_env``.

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
        out = step_env(env, spec, action)
        done = out.terminated or (out.truncated and not config.bootstrap_on_truncation)
        values = (obs, action, out.reward, out.next_obs, float(done), float(out.done))
        for k, v in zip(keys, values, strict=True):
            data[k].append(v)
        obs = out.policy_obs
    env.close()
    return {k: np.asarray(v, np.float64) for k, v in data.items()}


def _fill_buffers(buffer, ref, data: dict[str, np.ndarray], jdtype):
    """Writes ``data`` into the JAX buffer (returns its state) and the torch one; with a
    JAX buffer of ``demo_size`` D, its first D items go into the demo part (``load_demos``),
    the slots the torch buffer writes them to as well."""
    transitions = Transition(
        obs=jnp.asarray(data["obs"], jdtype), action=jnp.asarray(data["action"], jdtype),
        reward=jnp.asarray(data["reward"], jdtype), next_obs=jnp.asarray(data["next_obs"], jdtype),
        terminated=jnp.asarray(data["done"], jdtype), episode_end=jnp.asarray(data["episode_end"], jdtype))

    demo_size = buffer.demo_size

    @jax.jit
    def add_all(xs):
        state = buffer.init(jax.tree.map(lambda x: x[0], xs))
        if demo_size:
            state = buffer.load_demos(state, jax.tree.map(lambda x: x[:demo_size], xs))
        rest = jax.tree.map(lambda x: x[demo_size:], xs)
        return jax.lax.scan(lambda s, x: (buffer.add(s, x), None), state, rest)[0]

    for i in range(len(data["reward"])):
        ref.push(data["obs"][i], data["action"][i], data["reward"][i], data["next_obs"][i],
                 data["done"][i], episode_end=bool(data["episode_end"][i]))
    return add_all(transitions)


def describe_replay(config: Config) -> str:
    """The replay settings in a table's title, e.g. ``uniform replay, 3-step returns``."""
    replay = f"{config.buffer} replay"
    if config.buffer == "prioritized":
        replay += f" (alpha {config.per_alpha}, beta0 {config.per_beta0})"
    return replay + (f", {config.n_step}-step returns" if config.n_step > 1 else "")


def powered_priorities(buffer, buffer_state, dtype) -> np.ndarray:
    """Every slot's ``p^α`` (the sum tree's leaves) of a prioritized JAX buffer."""
    leaves = make_sum_tree(buffer.capacity, dtype=dtype).leaves  # the buffer's default fanout
    return np.array(leaves(buffer_state.tree))


class _Comparison:
    """One ``compare_updates`` run: both sides' states and the rows recorded so far."""

    def __init__(self, config: Config, jdtype, tdtype, demo_size: int = 0):
        torch, torch_ref, convert = torch_modules()
        self.torch, self.convert, self.config, self.jdtype = torch, convert, config, jdtype
        data = collect_transitions(config, max(1000, config.batch_size), config.seed)
        obs_dim, act_dim = data["obs"].shape[1], data["action"].shape[1]
        self.ts = train_step_for(config, obs_dim, act_dim, jdtype, demo_size)
        self.jax_state = jax.jit(self.ts.agent.init)(jax.random.PRNGKey(config.seed))
        self.ref = torch_ref.DDPG(config, obs_dim, act_dim, tdtype)
        convert.load_agent_state(self.ref, self.jax_state)
        buffer = self.ts.buffer
        self.buffer_state = _fill_buffers(buffer, self.ref.replay_buffer, data, jdtype)
        if int(buffer.num_ready(self.buffer_state)) != self.ref.replay_buffer.num_ready():
            raise ParityError(f"ready items: {int(buffer.num_ready(self.buffer_state))} (JAX) vs "
                              f"{self.ref.replay_buffer.num_ready()} (torch)")
        self.probe_obs = jnp.asarray(data["obs"], jdtype)
        self.probe_action = jnp.asarray(data["action"], jdtype)
        self.t_probe_obs = torch.from_numpy(data["obs"]).to(tdtype)
        self.t_probe_action = torch.from_numpy(data["action"]).to(tdtype)
        self.rows: dict[str, Row] = {}
        self.mismatches = 0
        self._learn = jax.jit(self._learn_fn)
        self._probe = jax.jit(self._probe_fn)

    def _learn_fn(self, key, agent_state: AgentState, buffer_state):
        """The train step's update and the priority update."""
        ts, config = self.ts, self.config
        new_state, info, sample, priorities = learn(ts.agent, ts.buffer, config.batch_size,
                                                    config.per_eps, key, agent_state, buffer_state)
        if ts.buffer.set_priorities is not None:
            buffer_state = ts.buffer.set_priorities(buffer_state, sample.indices, priorities)
        return new_state, buffer_state, info, sample

    def _probe_fn(self, state: AgentState, obs, action):
        nets, critic_1 = self.ts.agent.networks, self.ts.agent.critics.member(state.critic_params, 0)
        return nets.actor(state.actor_params, obs), nets.critic(critic_1, obs, action)

    def record(self, stage: int, name: str, a, b) -> None:
        self.rows.setdefault(name, Row(name, {})).stages[stage] = difference(a, b)

    def snapshot(self, stage: int) -> None:
        """The outputs on the probe set, the priorities and the whole agent state."""
        actor, critic = self._probe(self.jax_state, self.probe_obs, self.probe_action)
        with self.torch.no_grad():
            self.record(stage, "actor(s)", actor, self.ref.actor(self.t_probe_obs))
            self.record(stage, "critic(s, a)", critic,
                        self.ref.critic(self.t_probe_obs, self.t_probe_action)[:, 0])
        if self.ts.buffer.prioritized:
            self.record(stage, "priorities p^a",
                        powered_priorities(self.ts.buffer, self.buffer_state, self.jdtype),
                        self.ref.replay_buffer.powered())
        theirs = flatten_state(self.convert.agent_state_from_torch(self.ref))
        for name, value in flatten_state(self.jax_state).items():
            self.record(stage, name, value, theirs[name])

    def prime_priorities(self) -> tuple[Any, Any]:
        """Sets every ready item's priority to ``|δ| + per_eps`` under the initial networks,
        in both buffers, each from its own TD errors, so that the first compared update
        already draws and weighs by unequal priorities (fresh items all share the maximum).

        Returns:
          ``(jax δ [R], torch δ [R])`` over the ready slots in ascending order.
        """
        config, buffer, nets = self.config, self.ts.buffer, self.ts.agent.networks
        # Torch's ready slots; the JAX buffer has as many (checked at the start), and the
        # same ones (tests/test_torch_replay.py).
        slots = self.torch.nonzero(self.ref.replay_buffer.ready).flatten()

        @jax.jit
        def prime(agent_state: AgentState, buffer_state, slots):
            ring = buffer_state.ring
            exp = nstep.assemble(ring.data, slots, ring.insert_pos, ring.size, buffer.n_step,
                                 nstep.discount_powers(config.gamma, buffer.n_step))
            # Critic 1's δ, as the torch reference's (and the update's td_error).
            target, online = self.ts.agent.critics.member(
                (agent_state.critic_target, agent_state.critic_params), 0)
            next_q = nets.critic(target, exp.next_obs, nets.actor(agent_state.actor_target, exp.next_obs))
            td = exp.reward + exp.discount * next_q - nets.critic(online, exp.obs, exp.action)
            return buffer.set_priorities(buffer_state, slots, jnp.abs(td) + config.per_eps), td

        self.buffer_state, jax_td = prime(self.jax_state, self.buffer_state,
                                          jnp.asarray(slots.numpy(), jnp.int32))
        return jax_td, prime_torch_priorities(self.ref, config.per_eps)

    def target_noise(self, key):
        """The standard normal under the update's target policy smoothing, as the JAX
        update drew it from ``key`` (None without smoothing)."""
        if not self.config.target_policy_noise:
            return None
        shape = (self.config.batch_size, self.ts.agent.act_dim)
        return self.torch.from_numpy(np.array(target_noise_normal(update_key(key), shape, self.jdtype)))

    def update(self, k: int, key, compare: bool) -> None:
        """Update ``k`` on both sides; with ``compare``, record its quantities."""
        config, torch = self.config, self.torch
        self.jax_state, self.buffer_state, info, sample = self._learn(key, self.jax_state, self.buffer_state)
        slots = torch.from_numpy(np.asarray(sample.indices).astype(np.int64))
        if not self.ref.replay_buffer.is_ready(slots):
            raise ParityError(f"update {k}: JAX sampled a slot that the torch buffer holds no ready item in")
        if self.ts.buffer.prioritized:
            u = stratified_uniforms(key, config.batch_size, self.jdtype)
            own = self.ref.replay_buffer.find(torch.from_numpy(np.array(u)))
            self.mismatches += int((own != slots).sum())
        torch_info = self.ref.learn(slots, self.target_noise(key), self.ts.buffer.demo_size)
        if not compare:
            return
        batch = self.ref.replay_buffer.sample(slots)  # learn changes priorities only
        gamma_n = self.ref.gamma if batch.gamma_n is None else batch.gamma_n[:, 0]
        self.record(k, "batch reward", sample.experience.reward, batch.reward[:, 0])
        self.record(k, "batch discount", sample.experience.discount, (1 - batch.done[:, 0]) * gamma_n)
        if self.ts.buffer.prioritized:
            self.record(k, "weights", sample.weights, torch_info["weights"])
        self.record(k, "critic_loss", info.critic_loss, torch_info["critic_loss"])
        self.record(k, "actor_loss", info.actor_loss, torch_info["actor_loss"])
        self.record(k, "td_target", info.td_target, torch_info["target_q"][:, 0])
        self.record(k, "td_error", info.td_error, torch_info["td_error"][:, 0])
        self.snapshot(k)


def compare_updates(config: Config, steps: int = 500, dtype: str = "float32",
                    demo_size: int = 0) -> UpdateParity:
    """Runs ``steps`` updates of both implementations, each on the batch its own replay
    buffer gives, and compares them after 0, 1 and ``steps`` updates.

    Both buffers (``config.buffer``, ``config.n_step``) are filled with the same
    transitions (``config.env_id`` under random actions, ``max(1000, batch_size)`` of them,
    so a ``buffer_size`` below that wraps). Each update the train step's ``learn`` samples
    a batch; the torch reference reads the same slots (the uniform draws come from JAX's
    key); with prioritized replay it also draws its own slots from the same
    stratification uniforms, and the two draws must agree (``slot_mismatches``). Then
    both weigh, update, and (prioritized) set the new priorities. With prioritized
    replay, both first set every item's priority from their own TD errors under the
    initial networks (compared at stage 0), so that the first update is already weighted.

    Args:
      config: the run's config (sizes, learning rates, γ, τ, batch size, replay, seed).
      steps: number of updates (>= 1).
      dtype: ``"float32"`` or ``"float64"`` (JAX with ``jax_enable_x64``, torch.float64).
      demo_size: the first ``demo_size`` transitions are demonstrations: the JAX buffer's
        demo part, and the behaviour-cloning term's items on both sides (``bc_weight``).

    Raises:
      ValueError: bad ``steps`` or ``dtype``, or torch is not installed.
      ParityError: the torch buffer holds no ready item at a slot JAX sampled.
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps={steps!r} is invalid; allowed: an integer >= 1")
    with precision(dtype) as (jdtype, tdtype):
        run = _Comparison(config, jdtype, tdtype, demo_size)
        primed = run.prime_priorities() if run.ts.buffer.prioritized else None
        run.snapshot(0)
        if primed is not None:
            run.record(0, "td_error", *primed)
        base_key = jax.random.PRNGKey(config.seed + 1)
        for k in range(1, steps + 1):
            run.update(k, jax.random.fold_in(base_key, k), compare=k in (1, steps))
    tol = TOLERANCES[dtype]
    tolerances = {0: tol["forward"], 1: tol["one"]}
    if steps > 1:
        tolerances[steps] = tol["many"]
    draws = steps * config.batch_size if run.ts.buffer.prioritized else 0
    return UpdateParity(dtype, steps, tolerances, list(run.rows.values()), describe_replay(config),
                        draws, run.mismatches)


def prime_torch_priorities(ref, per_eps: float):
    """The torch half of priming: sets every ready item of ``ref``'s prioritized buffer to
    ``|δ| + per_eps`` under its current networks; returns ``δ [R]`` over the ready slots
    in ascending order."""
    torch, _, _ = torch_modules()
    buffer = ref.replay_buffer
    slots = torch.nonzero(buffer.ready).flatten()
    batch = buffer.sample(slots)
    with torch.no_grad():
        next_q = ref.critic_target(batch.next_state, ref.actor_target(batch.next_state))
        target = batch.reward + (1 - batch.done) * batch.gamma_n * next_q
        td = (target - ref.critic(batch.state, batch.action))[:, 0]
    buffer.update_priorities(slots, td.abs() + per_eps)
    return td
