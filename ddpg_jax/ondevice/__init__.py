"""The on-device loop: whole runs under ``lax.scan`` on a JAX environment, many at once.

- ``scan``: the pure pieces (``make_runner``, ``train``, ``train_many``);
- ``batch``: the runs of one compiled call (configs from seeds and values, names, memory);
- ``driver``: the host side (``train_runs``, ``resume_batch``): the batch cut into chunks
  (``batch_chunks``); ``chunk_loop``, the loop over a batch's segments, chunk by chunk, and
  ``batch_loop``, one chunk (progress, records, checkpoints, resume, divergence).
"""

from ddpg_jax.ondevice.scan import (
    ENV_KEY_STREAM,
    JAX_ENVS,
    Carry,
    EvalOut,
    Result,
    StepOut,
    check_env,
    make_runner,
    runs_sharding,
    seed_keys,
    segments,
    train,
    train_many,
)

__all__ = [
    "ENV_KEY_STREAM", "JAX_ENVS", "Carry", "EvalOut", "Result", "StepOut", "check_env",
    "make_runner", "runs_sharding", "seed_keys", "segments", "train", "train_many",
]
