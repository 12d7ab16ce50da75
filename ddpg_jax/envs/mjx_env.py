"""Gymnasium's MuJoCo tasks ``InvertedDoublePendulum-v5`` and ``HalfCheetah-v5`` as pure JAX
functions on MJX (MuJoCo's JAX physics), for loops under ``jit``, ``lax.scan`` and ``vmap``.

Reference: Gymnasium 1.4.0, ``gymnasium/envs/mujoco/inverted_double_pendulum_v5.py`` and
``half_cheetah_v5.py`` on ``mujoco_env.MujocoEnv``, each in its registered 1000-step
``TimeLimit``. The model is Gymnasium's own XML file (``envs/mujoco/assets``), with the
options it sets (integrator, timestep, solver, iterations, tolerance): MJX reads them from
the compiled ``MjModel``. A step is Gymnasium's ``do_simulation``: the action as the
control, ``frame_skip`` (5) MuJoCo steps; the observation, reward and termination are then
read from the data as Gymnasium reads them (for the double pendulum the tip's position and
the constraint force are those MuJoCo leaves after the step: with RK4, its last stage's).

- ``InvertedDoublePendulum-v5``: observation ``[x, sin θ1, sin θ2, cos θ1, cos θ2,
  clip(qvel, ±10), clip(qfrc_constraint[0], ±10)]`` (9); reward ``10 · (not terminated)
  - (0.01 x_tip² + (y_tip - 2)²) - (1e-3 ω1² + 5e-3 ω2²)``; terminated where
  ``y_tip <= 1``.
- ``HalfCheetah-v5``: observation ``[qpos[1:], qvel]`` (17,
  ``exclude_current_positions_from_observation``); reward ``Δx / dt - 0.1 Σ a²`` (the
  action as given); never terminated.

Reset (``reset_model``): ``qpos = init_qpos + U(-0.1, 0.1)``, ``qvel = init_qvel + 0.1 ·
N(0, 1)``, then ``mj_forward``. The state holds ``qpos``, ``qvel``, the solver's warm start
(``qacc_warmstart``, which MuJoCo keeps across steps) and the step count. The two solvers
(MuJoCo's C and MJX) do not agree bit for bit: ``tests/test_mjx_env.py`` bounds the gaps.

``mujoco`` and ``mujoco.mjx`` are imported on first use (the ``mjx`` extra). Float64 needs
``jax_enable_x64`` when the environment is built and when it runs.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.envs.jax_env import JaxEnv, JaxEnvSpec

INSTALL = "pip install 'ddpg_jax[mjx]'"  # the extra: mujoco-mjx, matching mujoco's version
FRAME_SKIP = 5  # both tasks' Gymnasium default
RESET_NOISE_SCALE = 0.1  # both tasks' Gymnasium default
MAX_EPISODE_STEPS = 1000  # both tasks' registered TimeLimit


class MjxState(NamedTuple):
    """One MuJoCo task's state (a pytree; batch it by ``vmap``).

    Attributes:
      qpos: ``[nq]`` joint positions.
      qvel: ``[nv]`` joint velocities.
      qacc_warmstart: ``[nv]`` the constraint solver's warm start (MuJoCo's field).
      t: ``[]`` int32, steps taken in this episode (Gymnasium's ``TimeLimit`` count).
    """

    qpos: jax.Array
    qvel: jax.Array
    qacc_warmstart: jax.Array
    t: jax.Array


class Task(NamedTuple):
    """A Gymnasium MuJoCo task: its model file and how it reads the data.

    ``observe(data) -> obs``; ``outcome(qpos_before, data, action, dt) -> (reward,
    terminated)`` after a step from ``qpos_before``.
    """

    env_id: str
    xml_file: str
    obs_dim: int
    observe: Any
    outcome: Any


def _idp_observe(d):
    return jnp.concatenate([d.qpos[:1], jnp.sin(d.qpos[1:]), jnp.cos(d.qpos[1:]),
                            jnp.clip(d.qvel, -10, 10), jnp.clip(d.qfrc_constraint, -10, 10)[:1]])


def _idp_outcome(qpos_before, d, action, dt):
    x, y = d.site_xpos[0, 0], d.site_xpos[0, 2]
    terminated = y <= 1
    v1, v2 = d.qvel[1], d.qvel[2]
    distance_penalty = 0.01 * x**2 + (y - 2) ** 2
    velocity_penalty = 1e-3 * v1**2 + 5e-3 * v2**2
    alive_bonus = jnp.where(terminated, 0.0, 10.0)
    return alive_bonus - distance_penalty - velocity_penalty, terminated


def _cheetah_observe(d):
    return jnp.concatenate([d.qpos[1:], d.qvel])


def _cheetah_outcome(qpos_before, d, action, dt):
    forward_reward = (d.qpos[0] - qpos_before[0]) / dt
    ctrl_cost = 0.1 * jnp.sum(jnp.square(action))
    return forward_reward - ctrl_cost, jnp.zeros((), bool)


TASKS = {
    "InvertedDoublePendulum-v5": Task("InvertedDoublePendulum-v5", "inverted_double_pendulum.xml",
                                      9, _idp_observe, _idp_outcome),
    "HalfCheetah-v5": Task("HalfCheetah-v5", "half_cheetah.xml", 17, _cheetah_observe,
                           _cheetah_outcome),
}


def import_mjx(env_id: str = "a MuJoCo task") -> tuple[Any, Any]:
    """``(mujoco, mujoco.mjx)``.

    Raises:
      ValueError: one line naming the install command, where either is missing.
    """
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # mjx prints that its GPU backend is absent
            import mujoco
            from mujoco import mjx
    except ImportError as e:
        raise ValueError(f"{env_id} on the device needs MuJoCo's MJX, which is not installed "
                         f"({e}); install it with: {INSTALL}") from None
    return mujoco, mjx


def mjx_installed() -> bool:
    """Whether ``mujoco.mjx`` can be imported (found without importing it)."""
    try:
        return importlib.util.find_spec("mujoco.mjx") is not None
    except ImportError:  # no mujoco at all
        return False


def assets_dir() -> Path:
    """Gymnasium's MuJoCo model files (``gymnasium/envs/mujoco/assets``)."""
    import gymnasium

    return Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets"


def load_model(path: str | Path, env_id: str = "a MuJoCo task") -> Any:
    """The compiled ``mujoco.MjModel`` of the XML file ``path``.

    Raises:
      ValueError: one line with the path and MuJoCo's reason, where it does not load.
    """
    mujoco, _ = import_mjx(env_id)
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except Exception as e:  # MuJoCo raises ValueError with the parser's message
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ValueError(f"model file {path} does not load: {reason}") from None


def _cast(tree: Any, dtype: Any) -> Any:
    """``tree`` with its floating JAX arrays in ``dtype``."""
    return jax.tree.map(lambda x: x.astype(dtype) if isinstance(x, jax.Array)
                        and jnp.issubdtype(x.dtype, jnp.floating) else x, tree)


class MjxTask(NamedTuple):
    """A MuJoCo task's pure functions (``StateEnv``'s shape, ``reset_to`` taking arrays).

    ``reset(key)``, ``reset_to(qpos, qvel, qacc_warmstart=None, t=0)``, ``step(state,
    action)``, each returning ``(state, obs)`` or ``(state, obs, reward, terminated,
    truncated)``; ``dt`` is ``timestep · frame_skip``; ``model`` the ``MjModel``.
    """

    reset: Any
    reset_to: Any
    step: Any
    obs_dim: int
    act_dim: int
    action_low: np.ndarray
    action_high: np.ndarray
    max_episode_steps: int
    dt: float
    model: Any


def make_mjx_task(env_id: str, dtype: Any = jnp.float32, xml_path: str | Path | None = None,
                  frame_skip: int = FRAME_SKIP, reset_noise_scale: float = RESET_NOISE_SCALE,
                  max_episode_steps: int = MAX_EPISODE_STEPS) -> MjxTask:
    """Builds Gymnasium's ``env_id`` (one of ``TASKS``) on MJX.

    Args:
      env_id: ``"InvertedDoublePendulum-v5"`` or ``"HalfCheetah-v5"``.
      dtype: float dtype of the state, observation and reward.
      xml_path: the model file (default: Gymnasium's, in ``assets_dir()``).
      frame_skip, reset_noise_scale, max_episode_steps: Gymnasium's arguments.

    Raises:
      ValueError: an unknown ``env_id``, MJX not installed, or a model file that does not load.
    """
    if env_id not in TASKS:
        raise ValueError(f"env_id={env_id!r} has no MJX task; allowed: {', '.join(map(repr, TASKS))}")
    task = TASKS[env_id]
    path = Path(xml_path) if xml_path is not None else assets_dir() / task.xml_file
    model = load_model(path, env_id)
    _, mjx = import_mjx(env_id)
    dtype = jnp.dtype(dtype)
    mx = _cast(mjx.put_model(model), dtype)
    base = _cast(mjx.make_data(mx), dtype)
    init_qpos = jnp.asarray(model.qpos0, dtype)
    dt = float(model.opt.timestep) * frame_skip

    def data_of(qpos, qvel, qacc_warmstart):
        return base.replace(qpos=qpos, qvel=qvel, qacc_warmstart=qacc_warmstart)

    def reset_to(qpos, qvel, qacc_warmstart=None, t=0):
        """Gymnasium's ``set_state(qpos, qvel)`` (``mj_forward``): ``(state, obs)``."""
        qpos, qvel = jnp.asarray(qpos, dtype), jnp.asarray(qvel, dtype)
        warm = jnp.zeros_like(qvel) if qacc_warmstart is None else jnp.asarray(qacc_warmstart, dtype)
        d = mjx.forward(mx, data_of(qpos, qvel, warm))
        return MjxState(qpos, qvel, warm, jnp.asarray(t, jnp.int32)), task.observe(d).astype(dtype)

    def reset(key):
        """``reset_model``: ``qpos0 + U(±scale)``, ``N(0, scale²)`` velocities; ``(state, obs)``."""
        key_pos, key_vel = jax.random.split(key)
        noise = jax.random.uniform(key_pos, (model.nq,), dtype, -reset_noise_scale, reset_noise_scale)
        qvel = reset_noise_scale * jax.random.normal(key_vel, (model.nv,), dtype)
        return reset_to(init_qpos + noise, qvel)

    def step(state, action):
        """``frame_skip`` MuJoCo steps with ``action`` (``[nu]``) as the control, then
        Gymnasium's observation, reward and termination; ``truncated`` from the
        ``max_episode_steps``-th step on."""
        action = jnp.asarray(action, dtype)
        d = data_of(state.qpos, state.qvel, state.qacc_warmstart).replace(ctrl=action)
        d, _ = jax.lax.scan(lambda d, _: (mjx.step(mx, d), None), d, None, length=frame_skip)
        reward, terminated = task.outcome(state.qpos, d, action, dt)
        new_state = MjxState(d.qpos, d.qvel, d.qacc_warmstart, state.t + 1)
        truncated = new_state.t >= max_episode_steps
        return (new_state, task.observe(d).astype(dtype), jnp.asarray(reward, dtype), terminated,
                truncated)

    low, high = np.asarray(model.actuator_ctrlrange, np.float64).T
    return MjxTask(reset, reset_to, step, task.obs_dim, model.nu, low.astype(dtype),
                   high.astype(dtype), max_episode_steps, dt, model)


def eval_starts_of(env_id: str):
    """``(episodes, eval_seed) -> [episodes, nq + nv]``: ``qpos`` and ``qvel`` after
    Gymnasium's ``reset(seed=eval_seed + i)``, read on the host."""

    def eval_starts(episodes: int, eval_seed: int) -> np.ndarray:
        import gymnasium as gym

        env = gym.make(env_id)
        starts = []
        for i in range(episodes):
            env.reset(seed=eval_seed + i)
            starts.append(np.concatenate([env.unwrapped.data.qpos, env.unwrapped.data.qvel]))
        env.close()
        return np.stack(starts)

    return eval_starts


def make_mjx_env(env_id: str, dtype: Any = jnp.float32, **kwargs: Any) -> JaxEnv:
    """``env_id`` (``make_mjx_task``, ``kwargs`` passed on) behind the loops' interface,
    ``jax_env.JaxEnv``, with Gymnasium's evaluation starts."""
    env = make_mjx_task(env_id, dtype, **kwargs)
    nq = env.model.nq
    spec = JaxEnvSpec(
        env_id=env_id, obs_dim=env.obs_dim, act_dim=env.act_dim,
        action_low=env.action_low, action_high=env.action_high,
        max_episode_steps=env.max_episode_steps, eval_starts=eval_starts_of(env_id),
        reset_to_start=lambda start: env.reset_to(start[:nq], start[nq:]),
        extra_metrics={},
    )
    return JaxEnv(env.reset, env.step, spec)
