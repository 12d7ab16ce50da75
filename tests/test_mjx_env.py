"""The MJX tasks (``InvertedDoublePendulum-v5``, ``HalfCheetah-v5``) against Gymnasium's
MuJoCo environments, from the same ``qpos``/``qvel`` under the same random actions
(``mjx_gaps.gaps``), in float32 and float64; ``jit == vmap`` bitwise; the reset's
distribution; their registration; and the bad-input lines (a missing extra names the install
command, a model file that does not load names the path).

Numbers (``experiments/envs/mjx_gaps.py``, seeds 0-2, 100 steps; the table is in
docs/environments.md): started from Gymnasium's state each step, MJX is within 4e-4 of
MuJoCo's C step in float32 and within a few ulps in float64; running freely, the runs
separate (the falling double pendulum in float32, the cheetah's contacts even in float64).
BOUNDS hold seed 0's gaps with a margin of about 5-10x; the free-run bounds of the
cheetah only catch a gross error.

Without ``mujoco-mjx`` installed, the tests that step the physics skip.

Covers: ddpg_jax/envs/mjx_env.py
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mjx_gaps import gaps, summary

from ddpg_jax.cli import main
from ddpg_jax.envs import JAX_ENVS, check_jax_env, mjx_env
from ddpg_jax.envs.mjx_env import INSTALL, TASKS, make_mjx_task
from ddpg_jax.info import environments

HAS_MJX = mjx_env.mjx_installed()
needs_mjx = pytest.mark.skipif(not HAS_MJX, reason=f"mujoco-mjx is not installed ({INSTALL})")
IDP, CHEETAH = "InvertedDoublePendulum-v5", "HalfCheetah-v5"

# (env_id, dtype) -> comparison -> max allowed gap (qpos, qvel, obs, reward) over 100 steps.
BOUNDS = {
    (IDP, "float32"): {"synced": (3e-5, 3e-4, 1.5e-4, 2.5e-4), "free": (0.2, 1.5, 1.5, 0.3)},
    # free: the contacts separate the runs (float64 too); the bound only catches a gross error
    (CHEETAH, "float32"): {"synced": (5e-5, 2e-3, 2e-3, 5e-5), "free": (3.0, 60.0, 60.0, 5.0)},
    (IDP, "float64"): {"synced": (5e-14, 3e-13, 3e-13, 2e-13), "free": (3e-9, 3e-8, 3e-8, 5e-9)},
}


def test_registered_for_the_device_loop_and_listed():
    assert {IDP, CHEETAH} <= set(JAX_ENVS) and set(TASKS) == {IDP, CHEETAH}
    assert {IDP, CHEETAH} <= set(environments()["device loop"])


def test_info_names_the_install_command_where_mjx_is_missing(monkeypatch):
    monkeypatch.setattr(mjx_env, "mjx_installed", lambda: False)
    listed = environments()["device loop"]
    assert f"{IDP} (needs: {INSTALL})" in listed and "Pendulum-v1" in listed


def test_a_missing_extra_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco.mjx", None)  # import mujoco.mjx raises ImportError
    with pytest.raises(ValueError) as e:
        check_jax_env(IDP)
    assert INSTALL in str(e.value) and IDP in str(e.value) and "\n" not in str(e.value)


def test_the_command_line_names_the_install_command_and_writes_nothing(monkeypatch, tmp_path,
                                                                       capsys):
    monkeypatch.setitem(sys.modules, "mujoco.mjx", None)
    run_dir = tmp_path / "runs"
    assert main(["train", "--on-device", "--env-id", IDP, "--seeds", "0-3", "--run-dir",
                 str(run_dir), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and INSTALL in err[0] and "Traceback" not in err[0], err
    assert not run_dir.exists()


@needs_mjx
@pytest.mark.parametrize("text", [None, "<mujoco><worldbody><body></mujoco>"])
def test_a_model_file_that_does_not_load_is_one_line_with_the_path(tmp_path, text):
    path = tmp_path / "model.xml"
    if text is not None:
        path.write_text(text)
    with pytest.raises(ValueError) as e:
        make_mjx_task(IDP, xml_path=path)
    message = str(e.value)
    assert message.startswith(f"model file {path} does not load: ") and "\n" not in message


@pytest.mark.parametrize("env_id", [IDP, CHEETAH])
def test_observation_reward_and_termination_read_the_data_as_gymnasium(env_id):
    """The tasks' ``observe`` and ``outcome`` on Gymnasium's own MjData after each of 60
    random steps give Gymnasium's observation, reward and termination (no MJX physics)."""
    gym = pytest.importorskip("gymnasium")
    pytest.importorskip("mujoco")
    env = gym.make(env_id).unwrapped
    env.reset(seed=5)
    task = TASKS[env_id]
    rng = np.random.default_rng(5)
    terminations = 0
    with jax.enable_x64(True):
        for _ in range(60):
            action = rng.uniform(-1.0, 1.0, env.action_space.shape)
            qpos_before = env.data.qpos.copy()
            obs, reward, terminated, _, _ = env.step(action)
            np.testing.assert_allclose(task.observe(env.data), obs, rtol=0, atol=1e-12)
            mine, done = task.outcome(qpos_before, env.data, action, env.dt)
            assert abs(float(mine) - reward) <= 1e-10 * max(1.0, abs(reward)) and bool(done) == terminated
            terminations += terminated
    assert env_id == CHEETAH or terminations > 0  # the pendulum falls: both branches are seen


def _check(env_id, dtype):
    with jax.enable_x64(dtype == "float64"):
        result = summary(gaps(env_id, jnp.dtype(dtype), steps=100, seed=0))
    names = ("qpos", "qvel", "obs", "reward")
    for kind, bounds in BOUNDS[(env_id, dtype)].items():
        for name, bound in zip(names, bounds, strict=True):
            assert result[kind][name] <= bound, (kind, name, result[kind])
        assert result[kind]["terminated_disagree"] == [], result[kind]
    assert result["reset_obs"] <= BOUNDS[(env_id, dtype)]["synced"][2]


@needs_mjx
@pytest.mark.slow
@pytest.mark.parametrize("env_id", [IDP, CHEETAH])
def test_float32_steps_stay_near_gymnasium(env_id):
    _check(env_id, "float32")


@needs_mjx
@pytest.mark.slow
def test_float64_steps_stay_near_gymnasium():
    _check(IDP, "float64")


@needs_mjx
@pytest.mark.slow
def test_jit_equals_vmap_bitwise_and_the_reset_distribution():
    env = make_mjx_task(IDP)
    keys = jax.random.split(jax.random.PRNGKey(3), 4)
    states, obs = jax.jit(jax.vmap(env.reset))(keys)
    actions = jnp.linspace(-1.0, 1.0, 4)[:, None]
    batched = jax.jit(jax.vmap(env.step))(states, actions)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    for i in range(4):
        state, single_obs = reset(keys[i])
        alone = jax.tree.leaves((state, single_obs, step(state, actions[i])))
        in_batch = jax.tree.leaves(jax.tree.map(lambda x, i=i: x[i], (states, obs, batched)))
        assert all(np.array_equal(a, b) for a, b in zip(alone, in_batch, strict=True))
    qpos0 = np.asarray(env.model.qpos0)
    assert np.all(np.abs(np.asarray(states.qpos) - qpos0) <= 0.1)
    assert obs.shape == (4, 9) and np.all(np.asarray(states.t) == 0)
