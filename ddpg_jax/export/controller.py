"""A trained DDPG actor as a controller that needs only numpy (``ddpg-jax export --format numpy``).

This file is copied beside ``actor.npz`` and imports nothing but numpy::

    from controller import load, act
    weights = load("actor.npz")
    action = act(weights, obs)  # obs: [obs_dim] or [N, obs_dim] -> action in the env's bounds

The forward pass, in float32 as the JAX actor runs it: where the actor has batch norms,
``bn(x) = (x - mean) / sqrt(var + 1e-5) * scale + bias`` with the running statistics;
``x = bn0(obs)``, then for each hidden layer ``x = relu(bnK(x @ fcK.kernel + fcK.bias))``,
then ``a = tanh(x @ fcN.kernel + fcN.bias)`` in [-1, 1], and the environment's action
``low + (a + 1) / 2 * (high - low)`` (in float64, returned as float32, as ``ddpg-jax
evaluate`` steps the environment).
"""

import numpy as np

BN_EPSILON = 1e-5  # flax's and torch's batch-norm ε, as the actor was trained with


def load(path):
    """The arrays of ``actor.npz``: ``fcK.kernel [fan_in, fan_out]``, ``fcK.bias``,
    ``bnK.{mean,var,scale,bias}`` where the actor has batch norms, ``action_low`` and
    ``action_high``."""
    with np.load(path) as f:
        return {name: f[name] for name in f.files}


def _bn(weights, name, x):
    if name + ".mean" not in weights:
        return x
    mul = weights[name + ".scale"] / np.sqrt(weights[name + ".var"] + np.float32(BN_EPSILON))
    return (x - weights[name + ".mean"]) * mul + weights[name + ".bias"]


def unit_action(weights, obs):
    """The actor's output ``a: [..., act_dim]`` in [-1, 1] for ``obs: [..., obs_dim]``."""
    x = _bn(weights, "bn0", np.asarray(obs, np.float32))
    k = 1
    while f"fc{k + 1}.kernel" in weights:
        x = x @ weights[f"fc{k}.kernel"] + weights[f"fc{k}.bias"]
        x = np.maximum(_bn(weights, f"bn{k}", x), np.float32(0))
        k += 1
    return np.tanh(x @ weights[f"fc{k}.kernel"] + weights[f"fc{k}.bias"])


def act(weights, obs):
    """The environment's action ``[..., act_dim]`` (float32, within its bounds) for ``obs``."""
    a = unit_action(weights, obs).astype(np.float64)
    low, high = weights["action_low"], weights["action_high"]
    return (low + (a + 1.0) * 0.5 * (high - low)).astype(np.float32)
