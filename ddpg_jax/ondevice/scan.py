"""A whole training run as one compiled call: a JAX environment (``envs.JaxEnv``),
``lax.scan`` over the same fused train step as the host loop, and ``vmap`` over runs.

``make_runner(config)`` returns the run's pure pieces: ``init(key, hyperparams)`` (network
init, env reset, first action), ``advance(carry, length)`` (``length`` environment steps:
scale the action, step, reset at an episode end, ``ts.step``) and ``evaluate(policy)``
(the ``eval_episodes`` fixed starts of the environment's spec, all vmapped, each episode
to its end, actor without noise). ``train(config, key)`` strings them together over the
run's segments (``segments``) and returns the curves as arrays; the host driver
(``ondevice.driver``) calls the same pieces one segment at a time, so a chunked run
equals a one-call run.

Seeding: ``ts.init(key)`` with ``key = PRNGKey(seed)``, as the host loop does, so a run's
network init, noise and sampling keys are the host loop's for the same seed. The
environment's key is ``fold_in(key, ENV_KEY_STREAM)``; each reset splits it once (the
first reset included), and ``ts.init`` never sees it.

Episode ends: the environment says where an episode ends (``terminated``, or
``truncated`` at its time limit); the scan then resets it, and the stored transition
bootstraps on truncation only (``stored`` in the train step, with
``bootstrap_on_truncation``), exactly as the host loop does. Each step reports whether an
episode ended there, with its return and length, so the episode records come from the
done flags, whatever the environment's episodes are like.
"""

from __future__ import annotations

import itertools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ddpg_jax.batch_chunks import MAX_RUNS
from ddpg_jax.config import Config
from ddpg_jax.envs import JAX_ENVS, JaxEnv, make_jax_env
from ddpg_jax.envs.perturbed import config_training_env
from ddpg_jax.pixel_format import base_id, pixels_id
from ddpg_jax.train_step import RUNS_AXIS, EnvTransition, TrainState, TrainStep, train_step_for

ENV_KEY_STREAM = 1  # the environment's key is fold_in(PRNGKey(seed), ENV_KEY_STREAM)
DEFAULT_CHUNK = 1_000  # steps per segment when neither evaluations nor checkpoints set one


class Carry(NamedTuple):
    """What one environment step hands the next (no batch axis; vmap adds one)."""

    train: TrainState
    action: jax.Array  # [act_dim] in [-1, 1]: the action to take next
    env: Any  # the environment's state pytree
    obs: jax.Array  # [obs_dim]: the observation ``action`` is for
    env_key: jax.Array  # split at each reset
    ep_return: jax.Array  # []: the current episode's return so far (the run's dtype)
    ep_len: jax.Array  # [] int32: the current episode's steps so far


class StepOut(NamedTuple):
    """Per environment step: ``done`` (bool), the finished episode's return and length
    where done (else 0), the step's losses (zeros before learning starts) and the updates
    so far."""

    done: jax.Array
    episode_return: jax.Array
    episode_length: jax.Array
    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array
    updates: jax.Array


class EvalOut(NamedTuple):
    """Per evaluation episode ``[eval_episodes]``: return, length (steps to termination or
    the time limit) and each of the spec's extra metrics (the mean over the episode's
    steps, as ``evaluation.evaluate`` counts them)."""

    returns: jax.Array
    lengths: jax.Array
    extras: dict[str, jax.Array]


class Result(NamedTuple):
    """A whole run's curves (vmap puts a runs axis in front of each).

    ``eval_steps [E]`` and ``eval: EvalOut [E, eval_episodes]``; per env step ``[T]``:
    ``episode_done``, ``episode_returns`` and ``episode_lengths`` (the finished episode's,
    where done, else 0); ``loss_steps [L]`` (multiples of ``log_every``) and ``losses
    [L, 3]`` (critic loss, actor loss, mean Q at those steps); ``state``, the final
    ``TrainState``.
    """

    eval_steps: jax.Array
    eval: EvalOut
    episode_done: jax.Array
    episode_returns: jax.Array
    episode_lengths: jax.Array
    loss_steps: jax.Array
    losses: jax.Array
    state: TrainState


class Runner(NamedTuple):
    init: Any
    advance: Any
    evaluate: Any
    ts: TrainStep
    env: JaxEnv


def check_env(env_id: str, pixels: bool = False) -> None:
    """Raises ``ValueError`` unless ``env_id`` (with ``pixels``: its ``envs.pixels_id``)
    has a JAX environment."""
    if pixels and pixels_id(env_id) not in JAX_ENVS:
        drawn = [base_id(i) for i in JAX_ENVS if base_id(i) is not None]
        raise ValueError(f"pixels=True is invalid for env_id={env_id!r} on the on-device loop; "
                         f"allowed: pixels=true with env_id {', '.join(map(repr, drawn))} (the "
                         "environments drawn in JAX), or without --on-device (the host loop)")
    if env_id not in JAX_ENVS:
        make_jax_env(env_id)  # raises, naming the ids that have one


def init_train_state(ts: TrainStep, key: jax.Array, hyperparams: Any = None) -> TrainState:
    """``ts.init(key)``, or ``ts.init(key, hyperparams)`` where they are given (vmapped
    float hyperparameters, ``ddpg_jax.hyperparams``)."""
    return ts.init(key) if hyperparams is None else ts.init(key, hyperparams)


def _scaler(spec, dtype):
    """``envs.scale_action`` for ``spec``'s bounds, in the run's dtype."""
    low = jnp.asarray(spec.action_low, dtype)
    high = jnp.asarray(spec.action_high, dtype)
    return lambda action: low + (action + 1.0) * 0.5 * (high - low)


def make_evaluate(env: JaxEnv, ts: TrainStep, starts: Any, dtype: Any):
    """``evaluate(policy) -> EvalOut`` on ``starts`` (``spec.eval_starts``), vmapped over
    the episodes and scanned to the time limit."""
    spec, scale = env.spec, _scaler(env.spec, dtype)

    def evaluate(policy) -> EvalOut:
        """The deterministic evaluation of ``evaluation.evaluate`` on the fixed starts: each
        episode counts until it terminates or reaches the time limit."""
        states, obs = jax.vmap(spec.reset_to_start)(starts)
        episodes = jax.tree.leaves(starts)[0].shape[0]

        def step(c, _):
            states, obs, active, ret, length, sums = c
            env_action = scale(ts.agent.act(policy, obs))
            sums = {name: sums[name] + jnp.where(active, metric(obs, env_action, jnp).astype(dtype), 0)
                    for name, metric in spec.extra_metrics.items()}
            states, obs, reward, terminated, truncated = jax.vmap(env.step)(states, env_action)
            ret = ret + jnp.where(active, reward, 0)
            length = length + active
            active = active & ~(terminated | truncated)
            return (states, obs, active, ret, length, sums), None

        zeros = jnp.zeros((episodes,), dtype)
        start = (states, obs, jnp.ones((episodes,), bool), zeros, jnp.zeros((episodes,), jnp.int32),
                 {name: zeros for name in spec.extra_metrics})
        (_, _, _, ret, length, sums), _ = jax.lax.scan(step, start, None, length=spec.max_episode_steps)
        # XLA turns a division by a constant into a product with its reciprocal: so does
        # this, so that a length known when compiling and one counted give the same bits.
        per_step = 1 / length.astype(dtype)
        return EvalOut(ret, length, {name: total * per_step for name, total in sums.items()})

    return evaluate


def make_runner(config: Config, env: JaxEnv | None = None, dtype: Any = jnp.float32) -> Runner:
    """The pure pieces of an on-device run of ``config`` (see the module docstring), in
    ``dtype`` (float32; float64 needs ``jax_enable_x64`` and serves comparisons, e.g. vmap
    against a loop without float32's rounding).

    Args:
      config: the run's config.
      env: the JAX environment (default: ``config.env_id``'s, ``envs.make_jax_env``).
      dtype: as above.

    Raises:
      ValueError: ``config.gym_id`` has no JAX environment, or ``config.demos``
        (demonstrations are the host loop's).
    """
    if config.demos:
        raise ValueError(f"demos={config.demos!r} is the host loop's; allowed: --demos without --on-device")
    if env is None:
        check_env(config.env_id, config.pixels)
        env = config_training_env(config, dtype)  # its own, unless randomize or train_* are on
    spec = env.spec
    # On a CPU a convolution inside the scan is far slower than a matmul (MatmulConv).
    ts = train_step_for(config, spec.obs_dim, spec.act_dim, dtype,
                        matmul_convs=jax.default_backend() == "cpu")
    scale = _scaler(spec, dtype)

    def reset(env_key):
        env_key, reset_key = jax.random.split(env_key)
        state, obs = env.reset(reset_key)
        return env_key, state, obs

    def init(key: jax.Array, hyperparams: Any = None) -> Carry:
        train_state = init_train_state(ts, key, hyperparams)
        env_key, env_state, obs = reset(jax.random.fold_in(key, ENV_KEY_STREAM))
        train_state, action, _ = ts.first_action(train_state, obs)
        return Carry(train_state, action, env_state, obs, env_key, jnp.zeros((), dtype),
                     jnp.zeros((), jnp.int32))

    def body(carry: Carry, _):
        env_state, next_obs, reward, terminated, truncated = env.step(carry.env, scale(carry.action))
        done = terminated | truncated
        env_key, reset_state, reset_obs = reset(carry.env_key)
        env_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state, env_state)
        env_key = jnp.where(done, env_key, carry.env_key)  # a key is spent only by a reset
        policy_obs = jnp.where(done, reset_obs, next_obs)
        transition = EnvTransition(carry.obs, carry.action, reward, next_obs, terminated, truncated)
        train_state, action, info = ts.step(carry.train, transition, policy_obs)
        ep_return = carry.ep_return + reward
        ep_len = carry.ep_len + 1
        zero, no_steps = jnp.zeros_like(ep_return), jnp.zeros_like(ep_len)
        out = StepOut(done, jnp.where(done, ep_return, zero), jnp.where(done, ep_len, no_steps),
                      info.critic_loss, info.actor_loss, info.q_mean, train_state.agent.step)
        carry = Carry(train_state, action, env_state, policy_obs, env_key,
                      jnp.where(done, zero, ep_return), jnp.where(done, no_steps, ep_len))
        return carry, out

    def advance(carry: Carry, length: int) -> tuple[Carry, StepOut]:
        """``length`` (static) environment steps; ``StepOut`` fields are ``[length]``."""
        return jax.lax.scan(body, carry, None, length=length)

    evaluate = make_evaluate(env, ts, spec.eval_starts(config.eval_episodes, config.eval_seed), dtype)
    return Runner(init, advance, evaluate, ts, env)


def chunk_steps(config: Config) -> int:
    """Steps per segment: ``eval_every``, else ``checkpoint_every``, else ``DEFAULT_CHUNK``."""
    return config.eval_every or config.checkpoint_every or DEFAULT_CHUNK


def segments(config: Config, start: int = 0) -> list[tuple[int, int, bool]]:
    """The run's segments after env step ``start``: ``(end, length, evaluate)``, ending at
    each multiple of ``chunk_steps`` and at ``total_steps``; a segment evaluates where
    ``eval_every`` divides its end, and the last one always (as the host loop)."""
    every, total = chunk_steps(config), config.total_steps
    ends = sorted({*range((start // every + 1) * every, total, every), total} - {start})
    out, begin = [], start
    for end in ends:
        on_grid = bool(config.eval_every) and end % config.eval_every == 0
        out.append((end, end - begin, on_grid or end == total))
        begin = end
    return out


def train(config: Config, key: jax.Array, hyperparams: Any = None, dtype: Any = jnp.float32) -> Result:
    """A whole run of ``config`` as pure JAX: ``jax.jit`` it, ``jax.vmap`` it over keys
    (``PRNGKey(seed)``) and stacked ``hyperparams``.

    Args:
      config: the run's config (its ``seed`` is not read: ``key`` is the seed).
      key: ``jax.random.PRNGKey(seed)``.
      hyperparams: float hyperparameters as arrays (None: the config's values).
      dtype: float dtype of the run (``make_runner``).

    Returns:
      A ``Result``.
    """
    runner = make_runner(config, dtype=dtype)
    carry = runner.init(key, hyperparams)
    evals, outs = [], []
    if config.eval_every:
        evals.append(jax.tree.map(lambda x: x[None], runner.evaluate(runner.ts.agent.policy_of(carry.train.agent))))
    for (length, do_eval), group in itertools.groupby(segments(config), key=lambda s: s[1:]):
        count = len(list(group))

        def chunk(c, _, length=length, do_eval=do_eval):
            c, out = runner.advance(c, length)
            return c, (out, runner.evaluate(runner.ts.agent.policy_of(c.train.agent)) if do_eval else None)

        carry, (out, ev) = jax.lax.scan(chunk, carry, None, length=count)
        outs.append(jax.tree.map(lambda x: x.reshape(-1, *x.shape[2:]), out))
        if do_eval:
            evals.append(ev)
    steps = jax.tree.map(lambda *xs: jnp.concatenate(xs), *outs)
    eval_steps = ([0] if config.eval_every else []) + [e for e, _, ev in segments(config) if ev]
    loss_steps = np.arange(config.log_every, config.total_steps + 1, config.log_every)
    losses = jnp.stack([steps.critic_loss, steps.actor_loss, steps.q_mean], -1)
    return Result(
        eval_steps=jnp.asarray(eval_steps, jnp.int32),
        eval=jax.tree.map(lambda *xs: jnp.concatenate(xs), *evals),
        episode_done=steps.done,
        episode_returns=steps.episode_return,
        episode_lengths=steps.episode_length,
        loss_steps=jnp.asarray(loss_steps, jnp.int32),
        losses=losses[loss_steps - 1],
        state=carry.train,
    )


def runs_sharding(runs: int) -> NamedSharding | None:
    """``NamedSharding`` of a leading runs axis over a 1-D mesh ``"runs"`` of all devices,
    where there are several and they divide ``runs`` (None: leave it to one device)."""
    devices = jax.devices()
    if len(devices) < 2 or runs % len(devices):
        return None
    return NamedSharding(Mesh(np.asarray(devices), ("runs",)), PartitionSpec("runs"))


def default_max_runs(n_runs: int) -> int:
    """The most runs of one vmapped call: ``batch_chunks.MAX_RUNS`` on a CPU, the whole
    batch elsewhere (a GPU gains from every run)."""
    return MAX_RUNS if jax.default_backend() == "cpu" else n_runs


def seed_keys(seeds) -> jax.Array:
    """``[R, 2]``: ``PRNGKey(seed)`` of each seed, as the host loop makes it."""
    return jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])


def train_many(config: Config, keys: jax.Array, hyperparams: Any = None,
               dtype: Any = jnp.float32) -> Result:
    """``jit(vmap(train))`` over ``keys [R, 2]`` (and stacked ``hyperparams``), with the runs
    axis sharded over the devices (``runs_sharding``)."""
    sharding = runs_sharding(keys.shape[0])
    fn = jax.vmap(lambda k, h: train(config, k, h, dtype), in_axes=(0, None if hyperparams is None else 0),
                  axis_name=RUNS_AXIS)
    if sharding is not None:
        keys = jax.device_put(keys, sharding)
        hyperparams = jax.device_put(hyperparams, sharding)
    return jax.jit(fn, out_shardings=sharding)(keys, hyperparams)
