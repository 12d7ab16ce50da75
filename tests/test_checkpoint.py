"""Checkpoint files: round trip, atomic writes, and every kind of bad file failing with
one clear line (truncated, corrupt, crafted pickle payloads, another config, an unknown
version), never a half-loaded state. Also the metrics files' rewind and the
environment snapshots a checkpoint carries.

Covers: ddpg_jax/atomic.py, ddpg_jax/runlog.py
"""

import io
import json
import os
import pickle
import zipfile

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import checkpoint as ckpt
from ddpg_jax.checkpoint import (
    CheckpointError,
    checkpoint_path,
    list_checkpoints,
    load_checkpoint,
    prune_checkpoints,
    read_header,
    remove_temporaries,
    save_checkpoint,
)
from ddpg_jax.config import Config
from ddpg_jax.envs import env_snapshot, make_env, restore_env
from ddpg_jax.runlog import RunLog, read_metrics, rewind
from ddpg_jax.train_step import train_step_for

CONFIG = Config(hidden_sizes=(8, 8), buffer_size=64, batch_size=8, learning_starts=8)


def _state(config=CONFIG):
    ts = train_step_for(config, 3, 1)
    return ts.init(jax.random.PRNGKey(0))


def _template(config=CONFIG):
    ts = train_step_for(config, 3, 1)
    return jax.eval_shape(ts.init, jax.random.PRNGKey(0))


def _equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.asarray(x).dtype == np.asarray(y).dtype and np.array_equal(x, y) for x, y in zip(la, lb, strict=True)
    )


@pytest.fixture
def saved(tmp_path):
    path = save_checkpoint(tmp_path / "c.npz", _state(), CONFIG.to_dict(), {"env_steps": 5})
    return path


def _one_line_naming(err: Exception, path) -> str:
    msg = str(err)
    assert "\n" not in msg
    assert str(path) in msg
    return msg


def test_round_trip_is_bitwise(saved):
    state, header = load_checkpoint(saved, _template())
    assert _equal(state, _state())
    assert header["config"] == CONFIG.to_dict() and header["extra"] == {"env_steps": 5}
    assert header["version"] == ckpt.VERSION
    assert type(state).__name__ == "TrainState"


def test_header_alone(saved):
    assert read_header(saved)["extra"]["env_steps"] == 5


def test_write_is_atomic(tmp_path, monkeypatch):
    path = save_checkpoint(tmp_path / "c.npz", _state(), CONFIG.to_dict())
    before = path.read_bytes()

    def broken_savez(f, **arrays):  # dies half-way through writing the temporary
        f.write(b"PK\x03\x04 half a file")
        raise OSError("disk full")

    monkeypatch.setattr(ckpt.np, "savez", broken_savez)
    with pytest.raises(OSError):
        save_checkpoint(path, _state(), CONFIG.to_dict())
    assert path.read_bytes() == before  # the old checkpoint is untouched
    assert [p.name for p in tmp_path.iterdir()] == ["c.npz"]  # no temporary left


def test_missing(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.npz", _template())


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.1])
def test_truncated(saved, keep):
    data = saved.read_bytes()
    saved.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(saved, _template())
    assert "is corrupt or not a ddpg_jax checkpoint" in _one_line_naming(e.value, saved)


def test_flipped_bytes_in_data(saved):
    data = bytearray(saved.read_bytes())
    start = data.find(b"fc1") + 400  # inside some array's data
    for i in range(start, start + 64):
        data[i] ^= 0xFF
    saved.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(saved, _template())
    assert "is corrupt" in _one_line_naming(e.value, saved)


def test_garbage_and_empty(tmp_path):
    for content in (b"", b"not a zip at all" * 100, os.urandom(4096)):
        path = tmp_path / "c.npz"
        path.write_bytes(content)
        with pytest.raises(CheckpointError) as e:
            load_checkpoint(path, _template())
        assert "is corrupt or not a ddpg_jax checkpoint" in _one_line_naming(e.value, path)


class _Payload:
    """Unpickling this would create a marker file: the proof that code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _pickle_cases(tmp_path, marker):
    good = dict(np.load(save_checkpoint(tmp_path / "good.npz", _state(), CONFIG.to_dict())))
    payload = np.empty((), dtype=object)
    payload[()] = _Payload(marker)

    raw = tmp_path / "raw.npz"  # a bare pickle named like a checkpoint
    raw.write_bytes(pickle.dumps(_Payload(marker)))

    leaf = tmp_path / "leaf.npz"  # one parameter replaced by a pickled object array
    name = next(k for k in good if "fc1" in k)
    with open(leaf, "wb") as f:
        np.savez(f, **{**good, name: payload})

    header = tmp_path / "header.npz"  # the header itself pickled
    with open(header, "wb") as f:
        np.savez(f, **{**good, "__header__": payload})

    member = tmp_path / "member.npz"  # a zip member that is a pickle, not .npy
    with zipfile.ZipFile(member, "w") as z:
        z.writestr("__header__.npy", pickle.dumps(_Payload(marker)))
    return [raw, leaf, header, member]


def test_pickle_payload_never_runs(tmp_path):
    marker = tmp_path / "pwned"
    for path in _pickle_cases(tmp_path, marker):
        loaders = [lambda p: load_checkpoint(p, _template())]
        if path.name != "leaf.npz":  # (its header is a good one)
            loaders.append(read_header)
        for load in loaders:
            with pytest.raises(CheckpointError) as e:
                load(path)
            # the same error as a corrupt file
            assert "is corrupt or not a ddpg_jax checkpoint" in _one_line_naming(e.value, path)
            assert not marker.exists()
    # sanity check of the payload: plain pickle would have run it
    pickle.loads(pickle.dumps(_Payload(marker)))
    assert marker.exists()


def test_other_network_sizes(saved):
    other = CONFIG.replace(hidden_sizes=(16, 8))
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(saved, _template(other))
    msg = _one_line_naming(e.value, saved)
    assert "does not match this config" in msg and "fc1" in msg


def test_other_depth(saved):
    with pytest.raises(CheckpointError, match="does not match this config: (missing|unexpected)"):
        load_checkpoint(saved, _template(CONFIG.replace(hidden_sizes=(8, 8, 8))))


def _rewrite_header(path, change):
    arrays = dict(np.load(path))
    header = json.loads(arrays["__header__"].tobytes())
    change(header)
    arrays["__header__"] = np.frombuffer(json.dumps(header).encode(), np.uint8)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def test_unknown_version(saved):
    _rewrite_header(saved, lambda h: h.update(version=99))
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(saved, _template())
    assert "format version 99" in _one_line_naming(e.value, saved)


def test_other_format_and_no_header(saved, tmp_path):
    _rewrite_header(saved, lambda h: h.update(format="something.else"))
    with pytest.raises(CheckpointError, match="corrupt or not a ddpg_jax checkpoint"):
        read_header(saved)
    plain = tmp_path / "plain.npz"
    np.savez(plain, x=np.zeros(3))
    with pytest.raises(CheckpointError, match="corrupt or not a ddpg_jax checkpoint: no header"):
        read_header(plain)


def test_huge_claimed_shape_is_refused_before_reading(saved, tmp_path):
    # A member whose .npy header claims 10^12 floats: refused from the header alone.
    good = dict(np.load(saved))
    name = next(k for k in good if "fc1" in k and "kernel" in k)
    fake = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        fake, {"descr": "<f4", "fortran_order": False, "shape": (10**12,)}
    )
    out = tmp_path / "bomb.npz"
    with zipfile.ZipFile(out, "w") as z:
        for k, v in good.items():
            if k == name:
                z.writestr(k + ".npy", fake.getvalue() + b"\0" * 16)
            else:
                buf = io.BytesIO()
                np.save(buf, v)
                z.writestr(k + ".npy", buf.getvalue())
    with pytest.raises(CheckpointError, match="does not match this config"):
        load_checkpoint(out, _template())


def test_checkpoint_directory(tmp_path):
    for step in (100, 300, 200, 400):
        save_checkpoint(checkpoint_path(tmp_path, step), {"x": jnp.zeros(2)}, {})
    (tmp_path / "step-0000000500.npz.abc123.tmp").write_bytes(b"half")
    (tmp_path / "notes.txt").write_text("not a checkpoint")
    assert [s for s, _ in list_checkpoints(tmp_path)] == [100, 200, 300, 400]
    prune_checkpoints(tmp_path, 2)
    assert [s for s, _ in list_checkpoints(tmp_path)] == [300, 400]
    assert [p.name for p in remove_temporaries(tmp_path)] == ["step-0000000500.npz.abc123.tmp"]
    assert list_checkpoints(tmp_path / "missing") == []


# -- metrics files -------------------------------------------------------------------


def _log(run_dir, n):
    with RunLog(run_dir) as log:
        for i in range(n):
            log.write("episode", episode=i + 1, step=200 * (i + 1), **{"return": -1.5 * i}, length=200)
        log.flush()
        return log.position()


def test_rewind_drops_records_after_the_checkpoint(tmp_path):
    position = _log(tmp_path, 3)
    whole = {n: (tmp_path / n).read_bytes() for n in position}
    with RunLog(tmp_path) as log:  # appends continue the running hash
        log.write("train", step=700, critic_loss=float("nan"))
    with open(tmp_path / "metrics.jsonl", "ab") as f:
        f.write(b'{"kind": "episode", "ep')  # a record cut short by a kill
    rewind(tmp_path, position)
    assert {n: (tmp_path / n).read_bytes() for n in position} == whole
    assert len(read_metrics(tmp_path)) == 3
    # appending after a rewind continues the same byte stream
    assert _log(tmp_path, 1)["metrics.jsonl"]["bytes"] > position["metrics.jsonl"]["bytes"]


def test_rewind_refuses_truncated_or_edited_files(tmp_path):
    position = _log(tmp_path, 3)
    jsonl = tmp_path / "metrics.jsonl"
    data = jsonl.read_bytes()
    jsonl.write_bytes(data[:-10])
    with pytest.raises(ValueError, match="metrics.jsonl.*is truncated") as e:
        rewind(tmp_path, position, source="checkpoint 'x.npz'")
    assert "\n" not in str(e.value)
    assert jsonl.read_bytes() == data[:-10]  # nothing changed
    jsonl.write_bytes(data.replace(b"-1.5", b"-2.5"))
    with pytest.raises(ValueError, match="differs from what checkpoint 'x.npz' recorded"):
        rewind(tmp_path, position, source="checkpoint 'x.npz'")
    with pytest.raises(ValueError, match="does not record"):
        rewind(tmp_path, {"metrics.jsonl": {"bytes": "ten"}})


def test_read_metrics_names_the_truncated_line(tmp_path):
    _log(tmp_path, 2)
    with open(tmp_path / "metrics.jsonl", "ab") as f:
        f.write(b'{"kind": "epis')
    with pytest.raises(ValueError, match=r"metrics.jsonl' line 3 is not valid JSON \(truncated"):
        read_metrics(tmp_path)


# -- environment snapshots -------------------------------------------------------------


def _roll(env, n, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(rng.uniform(-2, 2, (1,)).astype(np.float32))
        out.append((obs.tobytes(), r))
        if term or trunc:
            out.append(env.reset()[0].tobytes())
    return out


def test_pendulum_snapshot_mid_episode_continues_exactly():
    env, _ = make_env("Pendulum-v1")
    env.reset(seed=3)
    env.action_space.seed(3)
    _roll(env, 150)
    snap = json.loads(json.dumps(env_snapshot(env)))  # through JSON, as in a checkpoint
    assert set(snap) == {"np_random", "action_space_rng", "state", "elapsed_steps"}
    expected = _roll(env, 300)  # crosses two episode ends
    fresh, _ = make_env("Pendulum-v1")
    assert restore_env(fresh, snap, seed=3) is None
    assert _roll(fresh, 300) == expected


class _Opaque(gym.Wrapper):
    """Pendulum with its state hidden, like an environment whose state cannot be saved."""

    @property
    def unwrapped(self):
        return self

    @property
    def np_random(self):
        return self.env.unwrapped.np_random

    @np_random.setter
    def np_random(self, value):
        self.env.unwrapped.np_random = value


def test_snapshot_at_an_episode_start_replays_the_reset():
    env = _Opaque(gym.make("Pendulum-v1"))
    env.reset(seed=5)
    _roll(env, 10)
    reset_rng = env.unwrapped.np_random.bit_generator.state
    obs, _ = env.reset()
    snap = json.loads(json.dumps(env_snapshot(env, reset_rng)))
    assert "reset_rng" in snap and "state" not in snap
    expected = _roll(env, 250)
    fresh = _Opaque(gym.make("Pendulum-v1"))
    replayed = restore_env(fresh, snap, seed=5)
    assert np.array_equal(replayed, obs)
    assert _roll(fresh, 250) == expected
    mid = env_snapshot(env)  # mid-episode without a state: not resumable, and said so
    with pytest.raises(ValueError, match="cannot be captured"):
        restore_env(_Opaque(gym.make("Pendulum-v1")), mid, seed=5)


def test_snapshot_mid_episode_of_an_opaque_state_replays_the_reset_and_its_actions():
    env = _Opaque(gym.make("Pendulum-v1"))
    env.reset(seed=5)
    reset_rng = env.unwrapped.np_random.bit_generator.state
    env.reset()
    rng = np.random.default_rng(2)
    actions = [rng.uniform(-2, 2, (1,)).astype(np.float32) for _ in range(37)]
    for a in actions:
        obs, *_ = env.step(a)
    snap = json.loads(json.dumps(env_snapshot(env, reset_rng, actions)))
    assert len(snap["actions"]["values"]) == 37 and "state" not in snap
    expected = _roll(env, 400)  # the rest of the episode, and the next one
    fresh = _Opaque(gym.make("Pendulum-v1"))
    assert np.array_equal(restore_env(fresh, snap, seed=5), obs)
    assert _roll(fresh, 400) == expected
    # Actions that do not fit the action space, or a replay that runs past the episode's
    # end, are refused in one line.
    for damage, match in [(lambda s: s["actions"].update(values=[[1.0, 2.0]]), "action shape"),
                          (lambda s: s["actions"].update(dtype="|O"), "float arrays"),
                          (lambda s: s["actions"].update(values=[[0.0]] * 200), "ended it at step 200")]:
        bad = json.loads(json.dumps(snap))
        damage(bad)
        with pytest.raises(ValueError, match=match) as e:
            restore_env(_Opaque(gym.make("Pendulum-v1")), bad, seed=5)
        assert "\n" not in str(e.value)


@pytest.mark.parametrize("damage", [
    lambda s: s.pop("np_random"),
    lambda s: s.update(np_random={"bit_generator": "MT19937", "state": {}}),
    lambda s: s["np_random"].update(state="x"),
    lambda s: s["state"].update(values=[1.0]),
    lambda s: s["state"].update(values=["a", "b"]),
    lambda s: s["state"].update(dtype="|O"),
    lambda s: s.update(elapsed_steps=10**6),
    lambda s: s.update(elapsed_steps=-1),
])
def test_bad_snapshots_fail_clearly(damage):
    env, _ = make_env("Pendulum-v1")
    env.reset(seed=0)
    snap = json.loads(json.dumps(env_snapshot(env)))
    damage(snap)
    with pytest.raises(ValueError) as e:
        restore_env(make_env("Pendulum-v1")[0], snap, seed=0)
    assert "\n" not in str(e.value)
