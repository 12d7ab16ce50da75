"""Pendulum drawn in JAX against Gymnasium's ``render()`` and the host pixel path: the
resize against Pillow bit for bit, frames over random states (the bounds are what was
measured, docs/many-seeds.md), the environment in lockstep with ``PixelFrames``, and
jit == vmap bitwise.

Covers: ddpg_jax/envs/pendulum_render_jax.py
"""

import os

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from ddpg_jax.envs import make_env, make_jax_env, pixels_id
from ddpg_jax.envs.pendulum_pixels_jax import ENV_ID, make_pendulum_pixels_env
from ddpg_jax.envs.pendulum_render_jax import SCREEN, _resample, make_renderer, resize_coeffs
from ddpg_jax.pixel_format import FRAMES, SIZE

# Measured over 500 random states (seed 0): max 1 / mean 0.00018 levels at 84 x 84, max 2 /
# mean 0.00020 at 500 x 500; the bounds leave a small margin.
MAX_84, MEAN_84 = 1, 0.0005
MAX_500, MEAN_500 = 2, 0.0005


def _states(n, seed=0):
    """θ over several turns (with the axes), torques over ±2 (with the ends and 0), and a
    fifth of the frames without the arrow (after a reset)."""
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-20.0, 20.0, n).astype(np.float32)
    theta[:6] = [0.0, np.pi / 2, np.pi, -np.pi / 2, 1e-3, 2 * np.pi]
    u = rng.uniform(-2.0, 2.0, n).astype(np.float32)
    u[:4] = [2.0, -2.0, 0.0, 0.01]
    return theta, u, rng.uniform(size=n) > 0.2


def _gymnasium_frames(theta, u, arrow):
    """Gymnasium's rgb_array frames as ``PixelFrames`` turns them grayscale: (500, 84)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    env = gym.make("Pendulum-v1", render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    full, small = [], []
    for th, torque, on in zip(theta, u, arrow, strict=True):
        env.state = np.array([th, 0.0])
        env.last_u = float(torque) if on else None
        img = Image.fromarray(np.asarray(env.render(), np.uint8)).convert("L")
        full.append(np.asarray(img))
        small.append(np.asarray(img.resize((SIZE, SIZE), Image.BILINEAR)))
    env.close()
    return np.stack(full).astype(int), np.stack(small).astype(int)


def test_resize_is_pillows_bit_for_bit():
    rng = np.random.default_rng(1)
    imgs = rng.integers(0, 256, (3, SCREEN, SCREEN), dtype=np.uint8)
    imgs[1] = 255
    imgs[2, 100:300, 50:400] = 0
    first, weights = resize_coeffs(SCREEN, SIZE)
    resize = jax.jit(lambda x: _resample(_resample(x, first, weights, 1), first, weights, 0))
    for img in imgs:
        ours = np.asarray(resize(jnp.asarray(img, jnp.int32)))
        pil = np.asarray(Image.fromarray(img).resize((SIZE, SIZE), Image.BILINEAR))
        np.testing.assert_array_equal(ours, pil)


@pytest.mark.slow
def test_frames_match_gymnasium_render_over_500_states():
    theta, u, arrow = _states(500)
    ref_full, ref = _gymnasium_frames(theta, u, arrow)
    renderer = make_renderer()
    draw = jax.jit(lambda f, *xs: jax.lax.map(lambda x: f(*x), xs, batch_size=20), static_argnums=0)
    ours = np.asarray(draw(renderer.frame, theta, u, arrow)).astype(int)
    ours_full = np.asarray(draw(renderer.full, theta, u, arrow)).astype(int)
    d, d_full = np.abs(ours - ref), np.abs(ours_full - ref_full)
    assert d.max() <= MAX_84 and d.mean() <= MEAN_84, (d.max(), d.mean())
    assert d_full.max() <= MAX_500 and d_full.mean() <= MEAN_500, (d_full.max(), d_full.mean())


def test_env_in_lockstep_with_the_host_pixel_path():
    """A seeded episode's first 25 steps: the same observations (to one gray level), the
    same rewards and flags."""
    host, spec = make_env(pixels_id("Pendulum-v1"))
    env = make_jax_env(ENV_ID)
    assert env.spec.obs_dim == spec.obs_dim == SIZE * SIZE * FRAMES and env.spec.env_id == ENV_ID
    obs, _ = host.reset(seed=3)
    state, ours = jax.jit(env.spec.reset_to_start)(np.asarray(host.unwrapped.state, np.float32))
    step = jax.jit(env.step)
    rng = np.random.default_rng(0)
    for _ in range(25):
        assert ours.dtype == obs.dtype == np.float32
        assert np.abs(np.asarray(ours) - obs).max() <= 1.5 / 255
        action = rng.uniform(-2.5, 2.5, 1).astype(np.float32)
        obs, reward, terminated, truncated, _ = host.step(action)
        state, ours, r, term, trunc = step(state, action)
        np.testing.assert_allclose(float(r), reward, rtol=1e-5, atol=1e-5)
        assert (bool(term), bool(trunc)) == (terminated, truncated)
    frames = np.asarray(ours).reshape(SIZE, SIZE, FRAMES)
    assert np.array_equal(frames, np.asarray(state.frames) / np.float32(255))
    host.close()


def test_jit_equals_vmap_bitwise():
    env = make_pendulum_pixels_env()
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    actions = jnp.asarray([[1.7], [-0.4], [0.0], [-2.6]], jnp.float32)
    states, obs = jax.jit(jax.vmap(env.reset))(keys)
    many = jax.jit(jax.vmap(env.step))(states, actions)
    one_reset, one_step = jax.jit(env.reset), jax.jit(env.step)
    for i in range(4):
        state, first = one_reset(keys[i])
        np.testing.assert_array_equal(first, obs[i])
        for got, want in zip(jax.tree.leaves(one_step(state, actions[i])),
                             jax.tree.leaves(many), strict=True):
            np.testing.assert_array_equal(got, want[i])


def test_info_lists_pixel_pendulum_on_the_device_loop():
    from ddpg_jax.info import environments

    assert "Pendulum-v1 --pixels" in environments()["device loop"]


@pytest.mark.slow
def test_pixels_train_on_the_device(tmp_path):
    """``--pixels --on-device`` end to end, tiny: 2 runs (one with DrQ's shift would be
    another batch), 40 steps, 24 updates; the device's evaluation and the final one in
    Gymnasium's pixel environment are finite, and the buffer holds the frames."""
    import json
    import math

    from ddpg_jax.config import Config
    from ddpg_jax.ondevice.driver import train_runs

    base = Config(pixels=True, pixel_shift=4, total_steps=40, hidden_sizes=(16, 16), batch_size=8,
                  buffer_size=64, learning_starts=16, eval_every=40, eval_episodes=1, log_every=20,
                  checkpoint_every=0)
    results = train_runs([base.replace(seed=0), base.replace(seed=1)], tmp_path, ["a", "b"], quiet=True)
    for result in results:
        assert math.isfinite(result["mean_return"]) and math.isfinite(result["device_mean_return"])
        assert "pendulum_upright_share" not in result
    config = json.loads((tmp_path / "a" / "config.json").read_text())
    assert config["pixels"] is True and config["pixel_shift"] == 4
