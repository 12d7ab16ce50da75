"""--track tensorboard: event files that mirror metrics.jsonl, read back by TensorBoard."""

import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.loop import train
from ddpg_jax.runlog import read_metrics
from ddpg_jax.tracking import check_track, crc32c, make_tracker

TINY = dict(hidden_sizes=(32, 32), buffer_size=2_000, batch_size=32, learning_starts=32,
            eval_every=250, eval_episodes=2, log_every=100, checkpoint_every=0)


def test_crc32c_and_track_names():
    assert crc32c(b"123456789") == 0xE3069283  # the standard check value of CRC-32C
    check_track(None), check_track("tensorboard")
    with pytest.raises(ValueError, match="track='visdom' is invalid; allowed: 'tensorboard'"):
        check_track("visdom")


def test_tracker_writes_records_tensorboard_reads_back(tmp_path):
    tb = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator",
                             reason="the tensorboard extra is not installed "
                             "(pip install -e '.[tensorboard]'): no reader for the event files")
    tracker = make_tracker("tensorboard", tmp_path)
    tracker.write({"kind": "eval", "step": 0, "mean_return": -1200.5, "mean_length": 200.0})
    tracker.write({"kind": "episode", "episode": 1, "step": 200, "return": -1100.25, "length": 200})
    tracker.write({"kind": "train", "step": 300, "updates": 173, "critic_loss": 0.5,
                   "actor_loss": 3.0, "q_mean": "nan"})
    tracker.write({"kind": "train", "step": 400, "updates": 273, "critic_loss": 0.25,
                   "actor_loss": 2.0, "q_mean": -2.0})
    tracker.close()
    events = tb.EventAccumulator(str(tmp_path / "tensorboard"))
    events.Reload()
    assert set(events.Tags()["scalars"]) == {
        "eval/mean_return", "eval/mean_length", "charts/episodic_return", "charts/episodic_length",
        "train/updates", "losses/qf1_loss", "losses/actor_loss", "losses/qf1_values", "charts/SPS"}
    assert [(e.step, e.value) for e in events.Scalars("charts/episodic_return")] == [(200, -1100.25)]
    assert [(e.step, e.value) for e in events.Scalars("losses/qf1_loss")] == [(300, 0.5), (400, 0.25)]
    q = [(e.step, e.value) for e in events.Scalars("losses/qf1_values")]
    assert q[0][0] == 300 and np.isnan(q[0][1]) and q[1] == (400, -2.0)
    assert [e.step for e in events.Scalars("charts/SPS")] == [300, 400]


@pytest.mark.slow
def test_tensorboard_events_hold_the_records_and_change_no_metrics(tmp_path):
    pytest.importorskip("tensorboard", reason="the tensorboard extra is not installed "
                        "(pip install -e '.[tensorboard]'): no reader for the event files")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = Config(total_steps=500, **TINY)
    train(cfg, tmp_path / "plain", quiet=True)
    train(cfg, tmp_path / "tracked", quiet=True, track="tensorboard")
    for name in ("metrics.jsonl", "episodes.csv", "eval.json"):
        assert (tmp_path / "tracked" / name).read_bytes() == (tmp_path / "plain" / name).read_bytes()
    assert not (tmp_path / "plain" / "tensorboard").exists()

    events = EventAccumulator(str(tmp_path / "tracked" / "tensorboard"))  # checks the CRCs
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"charts/episodic_return", "charts/episodic_length", "losses/qf1_loss",
            "losses/actor_loss", "losses/qf1_values", "charts/SPS", "eval/mean_return",
            "eval/std_return", "eval/mean_length", "eval/pendulum_upright_share"} <= tags

    def scalars(tag):
        return [(e.step, e.value) for e in events.Scalars(tag)]

    def f32(x):
        return float(np.float32(x))

    records = read_metrics(tmp_path / "tracked")
    by_kind = {k: [r for r in records if r["kind"] == k] for k in ("episode", "train", "eval")}
    assert len(by_kind["episode"]) == 2 and len(by_kind["train"]) == 5
    assert scalars("charts/episodic_return") == [(r["step"], f32(r["return"])) for r in by_kind["episode"]]
    assert scalars("charts/episodic_length") == [(r["step"], r["length"]) for r in by_kind["episode"]]
    assert scalars("losses/qf1_loss") == [(r["step"], f32(r["critic_loss"])) for r in by_kind["train"]]
    assert scalars("losses/qf1_values") == [(r["step"], f32(r["q_mean"])) for r in by_kind["train"]]
    assert scalars("eval/mean_return") == [(r["step"], f32(r["mean_return"])) for r in by_kind["eval"]]
    sps = scalars("charts/SPS")
    assert [s for s, _ in sps] == [r["step"] for r in by_kind["train"]] and all(v > 0 for _, v in sps)


def test_wandb_is_offline_unless_configured(tmp_path, monkeypatch):
    from ddpg_jax.tracking import wandb_mode

    monkeypatch.setenv("HOME", str(tmp_path))  # no ~/.netrc
    for name in ("WANDB_MODE", "WANDB_API_KEY", "WANDB_BASE_URL", "NETRC"):
        monkeypatch.delenv(name, raising=False)
    assert wandb_mode() == "offline"
    (tmp_path / ".netrc").write_text("machine api.wandb.ai\n  login user\n  password secret\n")
    (tmp_path / ".netrc").chmod(0o600)
    assert wandb_mode() is None  # a key in ~/.netrc: wandb's own choice (online)
    (tmp_path / ".netrc").unlink()
    monkeypatch.setenv("WANDB_API_KEY", "x" * 40)
    assert wandb_mode() is None
    monkeypatch.delenv("WANDB_API_KEY")
    monkeypatch.setenv("WANDB_MODE", "disabled")
    assert wandb_mode() is None  # wandb reads WANDB_MODE itself


def test_missing_wandb_names_the_install_command(monkeypatch, tmp_path):
    import importlib.util


    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    with pytest.raises(ValueError, match=r"^track='wandb' needs the wandb package; install it with: "
                                         r"pip install \"ddpg_jax\[wandb\]\"$"):
        train(Config(total_steps=10, **TINY), tmp_path / "run", quiet=True, track="wandb")
    assert not (tmp_path / "run").exists()


def wandb_history(run_root) -> list[tuple[int, dict]]:
    """``(step, {tag: value})`` of every history record of the offline run under
    ``run_root``, read from its ``.wandb`` file: LevelDB's log format (32 KiB blocks of
    records with a 7-byte header: CRC, length, type) after a 7-byte ``:W&B`` header, each
    record a ``wandb_internal_pb2.Record`` (wandb 0.31 ships no Python reader of it)."""
    import json
    import struct

    from wandb.proto import wandb_internal_pb2

    (path,) = list(run_root.glob("wandb/offline-run-*/run-*.wandb"))
    data = path.read_bytes()
    assert data[:4] == b":W&B"
    pos, block, parts, rows = 7, 32768, b"", []
    while pos + 7 <= len(data):
        if block - pos % block < 7:  # a block's tail too short for a header is padding
            pos += block - pos % block
            continue
        length, kind = struct.unpack("<HB", data[pos + 4:pos + 7])
        parts += data[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind in (1, 4):  # a whole record, or the last piece of one
            record = wandb_internal_pb2.Record()
            record.ParseFromString(parts)
            parts = b""
            if record.WhichOneof("record_type") == "history":
                rows.append((record.history.step.num, {
                    item.key or "/".join(item.nested_key): json.loads(item.value_json)
                    for item in record.history.item}))
    return rows


@pytest.mark.slow
def test_wandb_offline_run_holds_the_records_of_metrics_jsonl(tmp_path, monkeypatch):
    pytest.importorskip("wandb", reason="the wandb extra is not installed (pip install -e '.[wandb]')")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_DIR", str(tmp_path / "wandb_dir"))
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = Config(total_steps=500, **TINY)
    train(cfg, tmp_path / "tracked", quiet=True, track="wandb")
    history = wandb_history(tmp_path / "wandb_dir")
    logged = {(step, tag): value for step, row in history for tag, value in row.items()
              if not tag.startswith("_") and tag != "charts/SPS"}
    expected = {}
    for r in read_metrics(tmp_path / "tracked"):
        for key, value in r.items():
            if key not in ("kind", "step", "episode") and isinstance(value, (int, float)):
                tag = {"return": "charts/episodic_return", "length": "charts/episodic_length",
                       "critic_loss": "losses/qf1_loss", "actor_loss": "losses/actor_loss",
                       "q_mean": "losses/qf1_values"}.get(key, f"{r['kind']}/{key}")
                expected[(r["step"], tag)] = value
    assert len(expected) > 20 and logged == expected  # the same numbers, exactly (JSON)
    sps = [row["charts/SPS"] for _, row in history if "charts/SPS" in row]
    assert len(sps) == 5 and all(v > 0 for v in sps)  # on each train record (the first: since step 0)
