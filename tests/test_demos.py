"""Demonstrations: the replay buffer's demo part, demo files, the behaviour-cloning term,
and their command-line errors.

Covers: ddpg_jax/cloning.py
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.cli import main
from ddpg_jax.cloning import BehaviourCloning, bc_loss, cloning_inputs
from ddpg_jax.demos import FIELDS, read_demos, save_demos
from ddpg_jax.replay import Transition, make_prioritized_buffer, make_uniform_buffer, nstep

GAMMA = 0.5
CAPACITY, DEMOS = 12, 4


def _item(i, end=0.0):
    """A transition whose obs and reward are its id, next_obs its id + 0.5."""
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return Transition(f([i]), f([0.0]), f(i), f([i + 0.5]), f(0.0), f(end))


def _stack(items):
    return jax.tree.map(lambda *x: jnp.stack(x), *items)


def _expected(chain, k, n):
    """The n-step (reward, discount, next_obs) of item k of ``chain`` [(id, end)], cut at
    an episode end and at the chain's end (bootstrapping there with γ^m)."""
    reward, m = 0.0, 0
    for j in range(k, min(k + n, len(chain))):
        reward += GAMMA**m * chain[j][0]
        m += 1
        if chain[j][1]:
            break
    return reward, GAMMA**m, chain[k + m - 1][0] + 0.5


@pytest.mark.parametrize("kind", ["uniform", "prioritized"])
def test_demo_part_is_kept_and_windows_stay_in_their_part(kind):
    make = make_uniform_buffer if kind == "uniform" else make_prioritized_buffer
    n = 3
    buf = make(CAPACITY, n, GAMMA, demo_size=DEMOS)
    demos = [(100 + i, i == 1) for i in range(DEMOS)]  # an episode end at demo 1, none at 3
    state = buf.load_demos(buf.init(_item(0)), _stack([_item(i, float(e)) for i, e in demos]))
    add = jax.jit(buf.add)
    agent = [(i, i % 7 == 6) for i in range(20)]  # wraps the agent's 8 slots twice
    for i, e in agent:
        state = add(state, _item(i, float(e)))
    ring = state if kind == "uniform" else state.ring
    np.testing.assert_array_equal(ring.data.obs[:DEMOS, 0], [100, 101, 102, 103])
    kept = agent[-(CAPACITY - DEMOS):]  # the agent's newest 8, oldest first: ids 12 .. 19
    # Items 18 and 19 have no complete window yet: not ready.
    assert int(buf.num_ready(state)) == DEMOS + len(kept) - 2
    slots = jnp.arange(CAPACITY)
    batch = nstep.assemble(ring.data, slots, ring.insert_pos, ring.size, n,
                           nstep.discount_powers(GAMMA, n), DEMOS)
    for slot in range(CAPACITY):
        item = int(ring.data.obs[slot, 0])
        chain, k = (demos, item - 100) if slot < DEMOS else (kept, item - kept[0][0])
        want = _expected(chain, k, n)
        got = (float(batch.reward[slot]), float(batch.discount[slot]), float(batch.next_obs[slot, 0]))
        if slot < DEMOS or item <= 17:
            assert got == pytest.approx(want), (slot, item)
    sample = buf.sample(jax.random.PRNGKey(0), state, 256)
    drawn = {int(ring.data.obs[s, 0]) for s in np.asarray(sample.indices)}
    assert drawn == {100, 101, 102, 103, 12, 13, 14, 15, 16, 17}


def test_a_buffer_without_demos_has_no_demo_part_and_a_bad_size_is_refused():
    assert make_uniform_buffer(10).load_demos is None and make_uniform_buffer(10).demo_size == 0
    with pytest.raises(ValueError, match=r"demo_size=9 is invalid; allowed: an integer in \[0, 8\]"):
        make_uniform_buffer(10, 2, demo_size=9)
    buf = make_uniform_buffer(10, demo_size=3)
    with pytest.raises(ValueError, match="allowed: 3 items"):
        buf.load_demos(buf.init(_item(0)), _stack([_item(i) for i in range(2)]))


def test_bc_loss_is_the_mean_over_demo_items_only():
    action = jnp.asarray([[0.5, 0.0], [1.0, 1.0], [0.0, 0.0]])
    demo = jnp.asarray([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0]])
    bc = BehaviourCloning(demo, jnp.asarray([1.0, 0.0, 1.0]), jnp.asarray(1.0))
    assert float(bc_loss(action, bc)) == pytest.approx((0.25 + 2.0) / 2)  # item 1 is the agent's
    assert float(bc_loss(action, bc._replace(mask=jnp.zeros(3)))) == 0.0
    assert cloning_inputs(action, None, jnp.asarray(0), 0.0, 0, jnp.float32) is None
    mask = jnp.asarray([True, False, True])
    weights = [float(cloning_inputs(action, mask, jnp.asarray(s), 2.0, 10, jnp.float32).weight)
               for s in (0, 5, 10, 20)]
    assert weights == pytest.approx([2.0, 1.0, 0.0, 0.0])


def _episode(length=5, obs_dim=3, act_dim=1, **changes):
    episode = {"obs": np.zeros((length, obs_dim)), "action": np.full((length, act_dim), 0.5),
               "reward": -np.ones(length), "next_obs": np.ones((length, obs_dim)),
               "terminated": np.zeros(length), "truncated": np.eye(1, length, length - 1)[0]}
    return {**episode, **changes}


def test_demo_file_round_trip(tmp_path):
    path = save_demos(tmp_path / "d.npz", "Pendulum-v1", [_episode(), _episode(3)])
    data = read_demos(path, "Pendulum-v1", 3, 1, 100)
    assert data["episodes"] == 2 and data["obs"].shape == (8, 3) and data["truncated"].sum() == 2
    assert set(FIELDS) <= set(data) and all(data[k].dtype == np.float32 for k in FIELDS)


@pytest.mark.parametrize("env_id, episode, message", [
    ("MountainCarContinuous-v0", _episode(), "holds transitions of 'Pendulum-v1'; allowed: a demo file of 'MountainCarContinuous-v0'"),
    ("Pendulum-v1", _episode(obs_dim=2), r"has 'obs' of shape \(5, 2\); allowed: \(5, 3\)"),
    ("Pendulum-v1", _episode(reward=np.array([-1, np.nan, -1, np.inf, -1])), "has 2 non-finite values in 'reward'"),
    ("Pendulum-v1", _episode(action=np.full((5, 1), 2.0)), r"actions outside \[-1, 1\]"),
    ("Pendulum-v1", _episode(200), "holds 200 transitions; allowed: 1 to 100"),
], ids=["another-env", "shapes", "non-finite", "action-range", "too-many"])
def test_bad_demo_files_are_one_line_errors(tmp_path, env_id, episode, message):
    path = save_demos(tmp_path / "d.npz", "Pendulum-v1", [episode])
    obs_dim = 2 if env_id.startswith("Mountain") else 3
    with pytest.raises(ValueError, match=message):
        read_demos(path, env_id, obs_dim, 1, 100)


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(ValueError, match="is not a file; allowed: a file written by ddpg-jax evaluate"):
        read_demos(tmp_path / "none.npz", "Pendulum-v1", 3, 1, 100)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot be read as .npz"):
        read_demos(tmp_path / "junk.npz", "Pendulum-v1", 3, 1, 100)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="is not a demo file"):
        read_demos(tmp_path / "other.npz", "Pendulum-v1", 3, 1, 100)


def _cli_error(argv, capsys):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    return err


def test_cli_bad_demo_input_writes_nothing(tmp_path, capsys):
    bad = save_demos(tmp_path / "nan.npz", "Pendulum-v1",
                     [_episode(obs=np.full((5, 3), np.nan))])
    other = save_demos(tmp_path / "car.npz", "MountainCarContinuous-v0", [_episode(obs_dim=2)])
    run = tmp_path / "run"
    cases = [(["--demos", str(bad)], "has 15 non-finite values in 'obs'"),
             (["--demos", str(other)], "holds transitions of 'MountainCarContinuous-v0'"),
             (["--demos", str(tmp_path / "missing.npz")], "is not a file"),
             (["--bc-weight", "0.5"], "bc_weight=0.5 is invalid; allowed: 0 without demos")]
    for flags, message in cases:
        err = _cli_error(["train", "--run-dir", str(run), "--total-steps", "10", *flags], capsys)
        assert err.startswith("ddpg-jax train: error: ") and message in err, err
        assert not run.exists()
    err = _cli_error(["train", "--on-device", "--demos", str(bad), "--run-dir", str(run)], capsys)
    assert "is the host loop's" in err and not run.exists()


def test_cli_save_transitions_needs_npz(tmp_path, capsys):
    err = _cli_error(["evaluate", str(tmp_path), "--save-transitions", str(tmp_path / "d.csv")], capsys)
    assert "save_transitions=" in err and "allowed: '.npz'" in err


@pytest.mark.slow
def test_evaluate_saves_transitions_that_train_keeps_in_its_demo_part(tmp_path, capsys):
    """A short run's policy recorded for one episode, then a run with those demos whose
    buffer wraps its agent part: the demos are still in the first slots at the end."""
    tiny = ["--hidden-sizes", "16", "16", "--batch-size", "16", "--learning-starts", "16",
            "--eval-every", "0", "--eval-episodes", "1", "--checkpoint-every", "0"]
    assert main(["train", "--total-steps", "200", "--run-dir", str(tmp_path / "a"), "--no-progress", *tiny]) == 0
    capsys.readouterr()
    demos = tmp_path / "demos.npz"
    assert main(["evaluate", str(tmp_path / "a"), "--episodes", "1", "--save-transitions", str(demos),
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    data = np.load(demos)
    assert str(data["env_id"]) == "Pendulum-v1" and data["obs"].shape == (200, 3)
    assert float(data["reward"].sum()) == pytest.approx(result["mean_return"], rel=1e-5)
    assert main(["train", "--total-steps", "500", "--buffer-size", "400", "--demos", str(demos),
                 "--bc-weight", "1.0", "--bc-steps", "100", "--run-dir", str(tmp_path / "b"),
                 "--no-progress", *tiny]) == 0
    from ddpg_jax.run import load_run

    _, _, state = load_run(tmp_path / "b")
    np.testing.assert_array_equal(np.asarray(state.buffer.data.obs[:200]), data["obs"])
    np.testing.assert_array_equal(np.asarray(state.buffer.data.action[:200]), data["action"])
    assert int(state.buffer.size) == 400 and json.loads((tmp_path / "b" / "config.json").read_text())["demos"] == str(demos)
