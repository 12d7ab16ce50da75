"""Pendulum from its rendered frames (``--pixels``): the observation, the shared encoder,
and a short run through the host loop.

Covers: ddpg_jax/pixel_format.py
"""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.agent import make_agent
from ddpg_jax.config import Config
from ddpg_jax.envs import make_env, pixels_id
from ddpg_jax.envs.pixels import FRAMES, SIZE, base_id
from ddpg_jax.loop import train
from ddpg_jax.ondevice import check_env
from ddpg_jax.replay.base import Batch
from ddpg_jax.runlog import read_metrics

OBS = SIZE * SIZE * FRAMES


def test_pixel_ids_round_trip():
    assert pixels_id("Pendulum-v1") == "ddpg_jax/Pendulum-pixels-v1"
    assert base_id("ddpg_jax/Pendulum-pixels-v1") == "Pendulum-v1"
    assert base_id("Pendulum-v1") is None
    assert Config(pixels=True).gym_id == "ddpg_jax/Pendulum-pixels-v1" and Config().gym_id == "Pendulum-v1"


def test_observation_is_three_stacked_grayscale_frames():
    env, spec = make_env(pixels_id("Pendulum-v1"))
    assert spec.obs_dim == OBS and spec.act_dim == 1
    obs, _ = env.reset(seed=0)
    frames = obs.reshape(SIZE, SIZE, FRAMES)
    assert obs.dtype == np.float32 and 0.0 <= obs.min() and obs.max() <= 1.0
    assert np.array_equal(frames[..., 0], frames[..., 2])  # a reset repeats its first frame
    for _ in range(3):
        obs, *_ = env.step(np.array([2.0], np.float32))
    moved = obs.reshape(SIZE, SIZE, FRAMES)
    assert not np.array_equal(moved[..., 0], moved[..., 2])  # the oldest frame first
    env.close()


@pytest.mark.slow
def test_encoder_is_shared_and_learns_from_the_critic():
    config = Config(pixels=True, hidden_sizes=(16, 16), batch_size=4, buffer_size=16, learning_starts=4)
    agent = make_agent(config, OBS, 1)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    assert "encoder" in state.critic_params and "encoder" not in state.actor_params
    assert sorted(state.critic_params["encoder"]) == ["conv1", "conv2", "conv3", "fc", "ln"]
    batch = _batch()
    new, info = jax.jit(agent.update)(jax.random.PRNGKey(1), state, batch)
    assert np.isfinite(float(info.critic_loss)) and np.isfinite(float(info.actor_loss))
    old_kernel = state.critic_params["encoder"]["conv1"]["kernel"]
    assert not np.array_equal(new.critic_params["encoder"]["conv1"]["kernel"], old_kernel)
    policy = agent.policy_of(new)
    assert policy.encoder is new.critic_params["encoder"]
    action = agent.act(policy, batch.obs[0])
    assert action.shape == (1,) and -1.0 <= float(action[0]) <= 1.0


@pytest.mark.slow
def test_twin_critics_have_an_encoder_each():
    """Each critic of the ensemble learns its own encoder; the actor reads critic 1's,
    and each target critic sees s' through its own."""
    config = Config(pixels=True, twin_critics=True, hidden_sizes=(16, 16), batch_size=4,
                    buffer_size=16, learning_starts=4)
    agent = make_agent(config, OBS, 1)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    kernel = np.asarray(state.critic_params["encoder"]["conv1"]["kernel"])
    assert kernel.shape[0] == 2 and not np.array_equal(kernel[0], kernel[1])
    batch = _batch()
    new, info = jax.jit(agent.update)(jax.random.PRNGKey(1), state, batch)
    new_kernel = np.asarray(new.critic_params["encoder"]["conv1"]["kernel"])
    assert not np.array_equal(new_kernel[0], kernel[0]) and not np.array_equal(new_kernel[1], kernel[1])
    np.testing.assert_array_equal(agent.policy_of(new).encoder["conv1"]["kernel"], new_kernel[0])
    nets = agent.networks
    targets = [jax.tree.map(lambda x, i=i: x[i], state.critic_target) for i in (0, 1)]
    next_action = nets.actor(state.actor_target, nets.encode(targets[0]["encoder"], batch.next_obs))
    q1, q2 = (nets.critic(t, nets.encode(t["encoder"], batch.next_obs), next_action) for t in targets)
    assert not np.allclose(q1, q2)
    np.testing.assert_allclose(info.td_target, batch.reward + batch.discount * jnp.minimum(q1, q2),
                               rtol=1e-5, atol=1e-6)


def _batch() -> Batch:
    rng = np.random.default_rng(0)
    f = lambda *shape: jnp.asarray(rng.uniform(size=shape), jnp.float32)  # noqa: E731
    return Batch(obs=f(4, OBS), action=f(4, 1) * 2 - 1, reward=f(4), next_obs=f(4, OBS),
                 discount=jnp.full((4,), 0.99, jnp.float32))


def test_pixels_on_the_device_only_where_drawn_in_jax():
    check_env("Pendulum-v1", pixels=True)  # envs.pendulum_pixels_jax
    with pytest.raises(ValueError, match="pixels=True is invalid for env_id='MountainCarContinuous-v0' "
                       "on the on-device loop; allowed: pixels=true with env_id 'Pendulum-v1'"):
        check_env("MountainCarContinuous-v0", pixels=True)


@pytest.mark.slow
def test_pixels_smoke_through_the_host_loop(tmp_path):
    """60 steps, 44 updates: losses and the evaluation finite (the fused step with the CNN
    is slow on CPU, so the run is short)."""
    config = Config(pixels=True, total_steps=60, hidden_sizes=(32, 32), batch_size=8,
                    buffer_size=100, learning_starts=16, eval_every=0, eval_episodes=1,
                    log_every=20, checkpoint_every=0)
    train(config, tmp_path / "run", quiet=True, progress=False)
    losses = [r[k] for r in read_metrics(tmp_path / "run") if r["kind"] == "train"
              for k in ("critic_loss", "actor_loss", "q_mean")]
    assert len(losses) == 9 and all(math.isfinite(x) for x in losses), losses
    final = json.loads((tmp_path / "run" / "eval.json").read_text())
    assert math.isfinite(final["mean_return"]) and "pendulum_upright_share" not in final


def test_rendering_frames_prints_no_display_warning():
    """pygame's SDL, asked for no driver, probes a display and prints "XDG_RUNTIME_DIR is
    invalid" where none is set; the pixel environment renders without one."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("SDL_VIDEODRIVER", "XDG_RUNTIME_DIR")}
    code = ("from ddpg_jax.envs import make_env, pixels_id\n"
            "env, _ = make_env(pixels_id('Pendulum-v1'))\n"
            "env.reset(seed=0)\n"
            "print(env.step([0.5])[0].shape)\n")
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"({OBS},)"
    assert "XDG_RUNTIME_DIR" not in r.stderr


def test_the_encoders_features_do_not_saturate_when_its_dense_layer_grows():
    """The LayerNorm before the tanh: scaled by 100 (as training had grown it without the
    norm, to a mean |pre-tanh| of 57), the dense layer gives the same features, which still
    differ from frame to frame."""
    from ddpg_jax.networks import Encoder

    frames = jax.random.uniform(jax.random.PRNGKey(1), (4, OBS))
    encoder = Encoder(SIZE, FRAMES)
    params = jax.jit(encoder.init)(jax.random.PRNGKey(0), frames)
    grown = {"params": {**params["params"], "fc": jax.tree.map(lambda x: 100.0 * x, params["params"]["fc"])}}
    apply = jax.jit(encoder.apply)
    features, grown_features = np.asarray(apply(params, frames)), np.asarray(apply(grown, frames))
    np.testing.assert_allclose(grown_features, features, atol=1e-4)
    assert np.mean(np.abs(grown_features) > 0.99) < 0.05
    assert float(grown_features.std(axis=0).mean()) > 0.1


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_the_matmul_convolutions_are_the_convolutions(dtype):
    from ddpg_jax.networks import Encoder

    with jax.enable_x64(dtype == "float64"):
        x = jax.random.uniform(jax.random.PRNGKey(1), (2, OBS), jnp.dtype(dtype))
        conv, mm = Encoder(SIZE, FRAMES), Encoder(SIZE, FRAMES, matmul_convs=True)
        params = jax.jit(conv.init)(jax.random.PRNGKey(0), x)
        same = jax.jit(mm.init)(jax.random.PRNGKey(0), x)  # same parameters, same initial values
        assert jax.tree.structure(params) == jax.tree.structure(same)
        assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(same), strict=True))

        def loss(enc):
            return lambda p: jnp.sum(enc.apply(p, x) ** 2)

        tol = 1e-5 if dtype == "float32" else 1e-12
        # Jitted, as training runs them: op by op, each small operation compiles on its own.
        np.testing.assert_allclose(jax.jit(mm.apply)(params, x), jax.jit(conv.apply)(params, x), rtol=tol, atol=tol)
        grads = jax.jit(jax.grad(loss(mm)))(params), jax.jit(jax.grad(loss(conv)))(params)
        for got, want in zip(*map(jax.tree.leaves, grads), strict=True):
            scale = max(1.0, float(jnp.max(jnp.abs(want))))
            assert float(jnp.max(jnp.abs(got - want))) <= tol * scale
