"""Test helper: the host's call into a train step as a ``pack`` of the seven values and a
``step(state, packed)``, so tests can keep one fixed input per step."""

from typing import Any, NamedTuple

import numpy as np

from ddpg_jax.train_step import TrainStep, host_transition


class HostCall(NamedTuple):
    pack: Any
    step: Any


def host_call(ts: TrainStep) -> HostCall:
    dtype = np.dtype(ts.agent.dtype)

    def pack(obs, action, reward, next_obs, terminated, truncated, policy_obs):
        return (host_transition(obs, action, reward, next_obs, terminated, truncated, dtype),
                np.asarray(policy_obs, dtype))

    def step(state, packed):
        return ts.step(state, *packed)

    return HostCall(pack, step)
