"""Robustness grids: the grid and its bad input, the perturbed JAX environment (nominal ==
the environment itself, latency, physical parameters), the JAX grid against Gymnasium's
wrappers, and ``ddpg-jax robustness`` on a finished run (one line and nothing written
for bad input).

Covers: ddpg_jax/robustness/__init__.py, ddpg_jax/robustness/grid.py
Covers: ddpg_jax/robustness/jax_grid.py, ddpg_jax/robustness/gym_grid.py
Covers: ddpg_jax/robustness/report.py, ddpg_jax/env_params.py, ddpg_jax/envs/perturbed.py
"""

import json
import shutil

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.cli import main
from ddpg_jax.config import Config
from ddpg_jax.envs import make_jax_env
from ddpg_jax.envs.perturbed import make_perturbed, training_draw, training_env
from ddpg_jax.robustness import make_grid
from ddpg_jax.robustness.gym_grid import ActionDelay, grid_returns
from ddpg_jax.robustness.jax_grid import make_grid_returns
from ddpg_jax.train_step import train_step_for

TINY = dict(total_steps=300, hidden_sizes=(16, 16), eval_every=0, eval_episodes=2,
            learning_starts=64, batch_size=32, checkpoint_every=100)


def _condition(perturbed, **values):
    c = perturbed.nominal()
    physical = {k: jnp.asarray(values.pop(k), jnp.float32) if k in values else v for k, v in c.physical.items()}
    return c._replace(physical=physical, **{k: jnp.asarray(v, c._asdict()[k].dtype) for k, v in values.items()})


def _rollout(env_step, state, actions):
    out = []
    for a in actions:
        state, obs, reward, *_ = env_step(state, jnp.asarray([a], jnp.float32))
        out.append((*np.asarray(obs).tolist(), float(reward)))
    return out


def test_the_default_grid_sweeps_each_axis_alone():
    grid = make_grid("Pendulum-v1")
    assert not grid.product and list(grid.axes) == ["obs_noise", "latency", "action_noise", "mass", "length"]
    assert len(grid.cells) == 4 + 2 + 2 + 2 + 2  # the nominal cell once
    assert make_grid("MountainCarContinuous-v0").axes.keys() == {"obs_noise", "latency", "action_noise"}
    grid = make_grid("Pendulum-v1", ["mass=0.5,1", "latency=0,1,2"])
    assert grid.product and len(grid.cells) == 6 and grid.cells[-1]["mass"] == 1.0


@pytest.mark.parametrize("specs, words", [
    (["mass=0,1"], ["mass=0.0", "a number > 0"]),
    (["latency=-1"], ["latency=-1.0", "[0, 100]"]),
    (["latency=0.5"], ["latency=0.5", "an integer"]),
    (["obs_noise=-0.1"], ["obs_noise=-0.1", ">= 0"]),
    (["inertia=1,2"], ["'inertia' is not a condition of Pendulum-v1", "allowed: obs_noise"]),
    (["mass"], ["grid='mass'", "NAME=V1,V2"]),
    (["mass=1,x"], ["not a number"]),
    (["mass=1,1"], ["gives a value twice"]),
    (["mass=1", "mass=2"], ["given twice"]),
    (["mass=1", "length=1", "gravity=9"], ["at most 2"]),
])
def test_bad_grid_axes_are_one_line(specs, words):
    with pytest.raises(ValueError) as e:
        make_grid("Pendulum-v1", specs)
    assert "\n" not in str(e.value) and all(w in str(e.value) for w in words), str(e.value)
    with pytest.raises(ValueError, match="not a condition of MountainCarContinuous-v0"):
        make_grid("MountainCarContinuous-v0", ["mass=1"])


@pytest.mark.parametrize("text, words", [
    ("mass=0:1", ["mass=0.0", "> 0"]), ("mass=2:1", ["LOW > HIGH"]), ("mass=1", ["NAME=LOW:HIGH"]),
    ("gravity=9:11,gravity=9:10", ["given twice"]), ("spin=1:2", ["'spin'", "mass, length"]),
])
def test_randomize_is_validated_in_the_config(text, words):
    with pytest.raises(ValueError) as e:
        Config(randomize=text)
    assert all(w in str(e.value) for w in words) and "randomize" in str(e.value)
    with pytest.raises(ValueError, match="has no physical parameters"):
        Config(env_id="MountainCarContinuous-v0", randomize="mass=1:2")
    with pytest.raises(ValueError, match="train_latency=-1"):
        Config(train_latency=-1)


def test_the_host_loop_refuses_randomization(tmp_path):
    from ddpg_jax.loop import train

    with pytest.raises(ValueError, match="randomize='mass=1:2' needs the on-device loop"):
        train(Config(randomize="mass=1:2"), tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_the_nominal_condition_is_the_environment_itself():
    env = make_jax_env("Pendulum-v1")
    perturbed = make_perturbed("Pendulum-v1", env, max_latency=3)
    start = env.spec.eval_starts(1, 10_000)[0]
    state, obs = perturbed.reset_in(perturbed.nominal(), start, jax.random.PRNGKey(1))
    base, base_obs = env.spec.reset_to_start(start)
    actions = np.sin(np.arange(40)) * 2.5  # beyond the torque limit too
    np.testing.assert_array_equal(obs, base_obs)
    assert _rollout(perturbed.step, state, actions) == _rollout(env.step, base, actions)
    plain, _ = jax.eval_shape(training_env("Pendulum-v1").reset, jax.random.PRNGKey(0))
    assert type(plain).__name__ == "PendulumState"  # off: the environment, unwrapped


def test_latency_applies_the_action_late_and_physics_changes_the_dynamics():
    env = make_jax_env("Pendulum-v1")
    perturbed = make_perturbed("Pendulum-v1", env, max_latency=2)
    start = env.spec.eval_starts(1, 10_000)[0]
    actions = [1.5, -0.5, 2.0, 0.3, -1.0]
    late, _ = perturbed.reset_in(_condition(perturbed, latency=2), start, jax.random.PRNGKey(0))
    base, _ = env.spec.reset_to_start(start)
    # Latency 2: the environment gets 0, 0 (the bounds' midpoint), then the actions in order.
    assert _rollout(perturbed.step, late, actions) == _rollout(env.step, base, [0.0, 0.0, *actions[:3]])
    late, _ = perturbed.reset_in(_condition(perturbed, latency=1), start, jax.random.PRNGKey(0))
    assert _rollout(perturbed.step, late, actions) == _rollout(env.step, base, [0.0, *actions[:4]])
    heavy, _ = perturbed.reset_in(_condition(perturbed, mass=2.0, max_torque=1.0), start, jax.random.PRNGKey(0))
    (*obs, _), = _rollout(perturbed.step, heavy, [1.5])
    theta, thetadot = float(start[0]), float(start[1])
    expected = thetadot + (15.0 * np.sin(theta) + 3.0 / 2.0 * 1.0) * 0.05  # torque clipped at 1
    np.testing.assert_allclose(obs[2], expected, atol=1e-6)


def test_training_draws_each_parameter_in_its_range():
    draw = training_draw("Pendulum-v1", {"mass": (0.7, 1.3)}, obs_noise=0.1, latency=1)
    conditions = jax.vmap(draw)(jax.random.split(jax.random.PRNGKey(0), 256))
    mass = np.asarray(conditions.physical["mass"])
    assert 0.7 <= mass.min() < 0.75 and 1.25 < mass.max() <= 1.3
    assert np.all(np.asarray(conditions.physical["length"]) == 1.0)
    assert np.all(np.asarray(conditions.latency) == 1) and np.allclose(conditions.obs_noise, 0.1)


def test_the_jax_grid_matches_gymnasium_wrappers():
    config = Config(hidden_sizes=(16, 16))
    ts = train_step_for(config, 3, 1)
    policy = ts.agent.policy_of(ts.init(jax.random.PRNGKey(3)).agent)
    cells = make_grid("Pendulum-v1", ["latency=0,1,3"]).cells
    on_jax = make_grid_returns("Pendulum-v1", ts, cells, 3, 10_000)(policy)
    act = jax.jit(ts.agent.act)
    in_gym = grid_returns(lambda obs: act(policy, obs), "Pendulum-v1", cells, 3, 10_000)
    np.testing.assert_allclose(on_jax, in_gym, rtol=2e-4)
    assert len({round(float(r), 3) for r in on_jax[:, 0]}) == 3  # latency changes the return


def test_action_delay_wrapper_resets_its_queue():
    env = ActionDelay(gym.make("Pendulum-v1"), 1)
    env.reset(seed=0)
    env.step(np.array([2.0], np.float32))
    env.reset(seed=0)
    assert list(env._queue) == [np.zeros(1, np.float32)]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A finished 300-step Pendulum run of the host loop."""
    from ddpg_jax.loop import train

    path = tmp_path_factory.mktemp("robust") / "run"
    train(Config(**TINY), path, quiet=True)
    return path


def _refused(capsys, argv, *words):
    assert main(["robustness", *map(str, argv)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and all(w in err for w in words), err


@pytest.mark.slow
def test_robustness_command_writes_the_table_and_figure(run, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["robustness", str(run), str(run), "--grid", "mass=0.8,1", "--grid", "obs_noise=0,0.1",
                 "--episodes", "2", "--out", str(out), "--json"]) == 0
    doc = json.loads((out / "robustness.json").read_text())
    assert doc["path"] == "jax" and len(doc["cells"]) == 4 and doc["statistic"] == "iqm_return"
    assert (out / "robustness.png").stat().st_size > 0 and len((out / "robustness.csv").read_text().splitlines()) == 5
    nominal = next(c for c in doc["cells"] if c["mass"] == 1.0 and c["obs_noise"] == 0.0)
    evaluated = json.loads((run / "eval.json").read_text())
    np.testing.assert_allclose(nominal["value"], evaluated["mean_return"], rtol=1e-4)
    assert nominal["ci_low"] == nominal["ci_high"] == nominal["value"]  # two copies of one run


@pytest.mark.slow
def test_robustness_bad_input_is_one_line_and_writes_nothing(run, tmp_path, capsys):
    out = tmp_path / "out"
    _refused(capsys, [run, "--grid", "mass=-1,1", "--out", out], "mass=-1.0", "a number > 0")
    _refused(capsys, [run, "--grid", "latency=-1", "--out", out], "latency=-1.0")
    _refused(capsys, [run, "--grid", "wind=1", "--out", out], "'wind' is not a condition", "allowed:")
    copy = tmp_path / "copy"
    shutil.copytree(run, copy)
    (copy / "checkpoints" / "step-0000000300.npz").unlink()
    _refused(capsys, [copy, "--out", out], "no final checkpoint", "total_steps=300", "newest is at step 200")
    _refused(capsys, [run, "--gymnasium", "--grid", "mass=1", "--out", out], "needs the JAX Pendulum-v1")
    assert not out.exists()


@pytest.mark.slow
def test_the_device_loop_draws_the_parameters_at_each_reset():
    from ddpg_jax.ondevice.scan import make_runner

    config = Config(**{**TINY, "randomize": "mass=0.5:1.5", "total_steps": 400})
    runner = make_runner(config)
    carry = runner.init(jax.random.PRNGKey(0))
    masses = []
    for _ in range(2):
        carry, _ = jax.jit(runner.advance, static_argnums=1)(carry, 200)
        masses.append(float(carry.env.condition.physical["mass"]))
    assert masses[0] != masses[1] and all(0.5 <= m <= 1.5 for m in masses)
