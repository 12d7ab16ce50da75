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
