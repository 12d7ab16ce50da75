"""--track tensorboard: event files that mirror metrics.jsonl, read back by TensorBoard."""

import numpy as np
import pytest

from ddpg_jax.config import Config
from ddpg_jax.loop import train
from ddpg_jax.runlog import read_metrics
from ddpg_jax.tracking import check, crc32c

TINY = dict(hidden_sizes=(32, 32), buffer_size=2_000, batch_size=32, learning_starts=32,
            eval_every=250, eval_episodes=2, log_every=100, checkpoint_every=0)


def test_crc32c_and_track_names():
    assert crc32c(b"123456789") == 0xE3069283  # the standard check value of CRC-32C
    check(None), check("tensorboard")
    with pytest.raises(ValueError, match="track='visdom' is invalid; allowed: 'tensorboard'"):
        check("visdom")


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
