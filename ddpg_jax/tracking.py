"""Run tracking: the records of ``metrics.jsonl``, mirrored to TensorBoard event files or
to Weights & Biases.

``metrics.jsonl`` stays the source of truth. ``RunLog`` hands every record it writes to
a tracker, which turns it into scalars under CleanRL's tag names where CleanRL has one:

=========  ===================  ==========================================
record     field                tag
=========  ===================  ==========================================
episode    return / length      charts/episodic_return, charts/episodic_length
train      critic_loss          losses/qf1_loss
train      actor_loss           losses/actor_loss
train      q_mean               losses/qf1_values
train      (wall clock)         charts/SPS: env steps/s since the previous
                                train record, evaluations included
eval       every number         eval/<field> (eval/mean_return, ...)
any        any other number     <kind>/<field> (train/updates, ...)
=========  ===================  ==========================================

The tracker only reads records, so a tracked run writes the same metrics files as an
untracked one. The event files are written here, in TensorBoard's record format
(length, masked CRC-32C, a serialized ``Event`` protobuf, masked CRC-32C), without a
TensorBoard or TensorFlow dependency: tensorboardX, the usual light writer, imports
torch whenever torch is installed, which costs a training run seconds. Viewing the runs
needs ``tensorboard`` itself (``pip install "ddpg_jax[tensorboard]"``).

``--track wandb`` logs the same scalars under the same tags with ``wandb.log`` at the
record's step, the run's config.json as the W&B config (``pip install "ddpg_jax[wandb]"``).
It stays offline (``mode="offline"``, files under ``RUN_DIR/wandb``; ``wandb sync`` uploads
them) unless the user has configured W&B: ``WANDB_MODE`` set (respected as it is), or an
API key in ``WANDB_API_KEY`` or ``~/.netrc``. ``WANDB_DIR``, ``WANDB_PROJECT`` (default
``ddpg_jax``) and ``WANDB_ENTITY`` are wandb's own.
"""

from __future__ import annotations

import json
import math
import netrc
import os
import socket
import struct
import time
from pathlib import Path
from typing import Any

TRACKERS = ("tensorboard", "wandb")
TENSORBOARD_DIR = "tensorboard"  # inside the run directory
WANDB_DIR = "wandb"  # inside the run directory, unless WANDB_DIR is set
TAGS = {
    ("episode", "return"): "charts/episodic_return",
    ("episode", "length"): "charts/episodic_length",
    ("train", "critic_loss"): "losses/qf1_loss",
    ("train", "actor_loss"): "losses/actor_loss",
    ("train", "q_mean"): "losses/qf1_values",
}
SKIP = {"kind", "step", "episode"}  # the x axis and counters, not quantities


def check_track(kind: str | None) -> None:
    """Raises ValueError unless ``kind`` is None or one of ``TRACKERS``."""
    if kind is not None and kind not in TRACKERS:
        allowed = " or ".join(repr(k) for k in TRACKERS)
        raise ValueError(f"track={kind!r} is invalid; allowed: {allowed} (or no --track)")


def check_tracker_installed(kind: str | None) -> None:
    """Raises ValueError (one line, with the install command) if ``kind``'s package is
    missing; call it before anything is written."""
    check_track(kind)
    if kind == "wandb":
        import importlib.util

        if importlib.util.find_spec("wandb") is None:
            raise ValueError("track='wandb' needs the wandb package; install it with: "
                             "pip install \"ddpg_jax[wandb]\"")


def make_tracker(kind: str | None, run_dir: str | Path):
    """The tracker ``kind`` for ``run_dir`` (None: no tracking)."""
    check_tracker_installed(kind)
    if kind == "wandb":
        return WandbTracker(Path(run_dir))
    return None if kind is None else TensorBoardTracker(Path(run_dir) / TENSORBOARD_DIR)


class Scalars:
    """A record's numbers under their tags, plus ``charts/SPS`` on train records (the
    tags of the table above)."""

    def __init__(self):
        self._last: tuple[int, float] | None = None  # (step, time) of the last train record

    def __call__(self, record: dict[str, Any], now: float) -> dict[str, float]:
        kind, step = record["kind"], int(record["step"])
        values = {}
        for key, value in record.items():
            number = _number(value)
            if key not in SKIP and number is not None:
                values[TAGS.get((kind, key), f"{kind}/{key}")] = number
        if kind == "train":
            if self._last is not None and step > self._last[0] and now > self._last[1]:
                values["charts/SPS"] = (step - self._last[0]) / (now - self._last[1])
            self._last = (step, now)
        elif self._last is None:
            self._last = (step, now)
        return values


class TensorBoardTracker:
    """Writes each record's numbers as TensorBoard scalars, at the record's ``step``."""

    def __init__(self, logdir: str | Path):
        logdir = Path(logdir)
        logdir.mkdir(parents=True, exist_ok=True)
        now = time.time()
        self.path = logdir / f"events.out.tfevents.{int(now)}.{socket.gethostname()}.ddpg_jax"
        self._file = self.path.open("ab")
        self._write_event(_event(now, 0, file_version="brain.Event:2"))
        self._scalars = Scalars()

    def write(self, record: dict[str, Any]) -> None:
        """Adds the scalars of one ``metrics.jsonl`` record."""
        now = time.time()
        values = self._scalars(record, now)
        if values:
            self._write_event(_event(now, int(record["step"]), scalars=values))
            self._file.flush()

    def close(self) -> None:
        self._file.close()

    def _write_event(self, event: bytes) -> None:
        header = struct.pack("<Q", len(event))
        self._file.write(header + struct.pack("<I", _masked_crc(header)) + event
                         + struct.pack("<I", _masked_crc(event)))


def wandb_mode() -> str | None:
    """The ``mode`` for ``wandb.init``: None (wandb's own choice) where the user has
    configured W&B (``WANDB_MODE`` set, or an API key in ``WANDB_API_KEY`` or the netrc
    entry of ``WANDB_BASE_URL``'s host), else ``"offline"``."""
    if os.environ.get("WANDB_MODE") or os.environ.get("WANDB_API_KEY"):
        return None
    host = os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai").split("://")[-1].split("/")[0]
    try:
        found = netrc.netrc().authenticators(host)
    except (OSError, netrc.NetrcParseError):
        found = None
    return None if found else "offline"


class WandbTracker:
    """Logs each record's numbers to a W&B run at the record's ``step`` (offline unless
    W&B is configured: ``wandb_mode``)."""

    def __init__(self, run_dir: Path):
        import wandb

        config_file = run_dir / "config.json"
        config = json.loads(config_file.read_text()) if config_file.exists() else {}
        directory = os.environ.get("WANDB_DIR") or run_dir / WANDB_DIR
        Path(directory).mkdir(parents=True, exist_ok=True)
        self.run = wandb.init(project=os.environ.get("WANDB_PROJECT", "ddpg_jax"),
                              name=run_dir.name, dir=str(directory), config=config,
                              mode=wandb_mode())
        self._scalars = Scalars()

    def write(self, record: dict[str, Any]) -> None:
        values = self._scalars(record, time.time())
        if values:
            self.run.log(values, step=int(record["step"]))

    def close(self) -> None:
        self.run.finish()


def _number(value: Any) -> float | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value)
    if value in ("nan", "inf", "-inf"):  # RunLog writes non-finite floats as strings
        return float(value)
    return None


# -- the protobuf wire format of tensorflow.Event, for the few fields used here --------
# Event: wall_time (1, double), step (2, int64), file_version (3, string), summary (5).
# Summary: value (1, repeated Value). Summary.Value: tag (1, string), simple_value (2, float).


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        if n:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def _field_bytes(number: int, data: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(data)) + data


def _event(wall_time: float, step: int, *, file_version: str | None = None,
           scalars: dict[str, float] | None = None) -> bytes:
    out = b"\x09" + struct.pack("<d", wall_time) + b"\x10" + _varint(step & (2**64 - 1))
    if file_version is not None:
        out += _field_bytes(3, file_version.encode())
    if scalars:
        summary = b"".join(
            _field_bytes(1, _field_bytes(1, tag.encode()) + b"\x15" + struct.pack("<f", _f32(v)))
            for tag, v in scalars.items()
        )
        out += _field_bytes(5, summary)
    return out


def _f32(value: float) -> float:
    """``value`` as float32 can hold it (struct refuses finite values out of range)."""
    if math.isfinite(value) and abs(value) > 3.4028234663852886e38:
        return math.copysign(math.inf, value)
    return value


def _crc32c_table() -> list[int]:
    table = []
    for i in range(256):
        crc = i
        for _ in range(8):
            crc = (crc >> 1) ^ 0x82F63B78 if crc & 1 else crc >> 1
        table.append(crc)
    return table


_CRC_TABLE = _crc32c_table()


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli), the checksum of TensorFlow's record format."""
    crc = 0xFFFFFFFF
    for byte in data:
        crc = _CRC_TABLE[(crc ^ byte) & 0xFF] ^ (crc >> 8)
    return crc ^ 0xFFFFFFFF


def _masked_crc(data: bytes) -> int:
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + 0xA282EAD8) & 0xFFFFFFFF
