"""DrQ's random shift (``pixel_shift``): each image is a crop of its edge-padded self, the
offsets vary per sample and are shared by a sample's frames, 0 is the identity, the
config checks the switch, and an update with it stays finite and differs from one
without."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax.agent import make_agent
from ddpg_jax.config import Config
from ddpg_jax.pixel_format import FRAMES, SIZE
from ddpg_jax.random_shift import random_shift
from ddpg_jax.replay.base import Batch

OBS = SIZE * SIZE * FRAMES


def _obs(n, seed=0):
    return jnp.asarray(np.random.default_rng(seed).uniform(size=(n, OBS)), jnp.float32)


def test_each_image_is_a_crop_of_its_padded_self():
    obs = _obs(16)
    out = np.asarray(jax.jit(random_shift, static_argnums=2)(jax.random.PRNGKey(0), obs, 4))
    images = np.asarray(obs).reshape(16, SIZE, SIZE, FRAMES)
    padded = np.pad(images, ((0, 0), (4, 4), (4, 4), (0, 0)), mode="edge")
    found = []
    for i in range(16):
        shifted = out[i].reshape(SIZE, SIZE, FRAMES)
        hits = [(dy, dx) for dy in range(9) for dx in range(9)
                if np.array_equal(shifted, padded[i, dy:dy + SIZE, dx:dx + SIZE])]
        assert len(hits) == 1, (i, hits)  # every frame of the sample at the same offset
        found.append(hits[0])
    assert len(set(found)) > 4  # offsets drawn per sample


def test_zero_is_the_identity():
    obs = _obs(3)
    assert random_shift(jax.random.PRNGKey(0), obs, 0) is obs


def test_config_checks_the_switch():
    assert Config(pixels=True, pixel_shift=4).pixel_shift == 4
    with pytest.raises(ValueError, match="pixel_shift"):
        Config(pixel_shift=4)
    with pytest.raises(ValueError, match="pixel_shift"):
        Config(pixels=True, pixel_shift=-1)


def test_an_update_with_the_shift_is_finite_and_shifted():
    batch = Batch(obs=_obs(4, 1), action=jnp.zeros((4, 1)), reward=jnp.ones(4),
                  next_obs=_obs(4, 2), discount=jnp.full((4,), 0.99))
    infos = []
    for shift in (0, 4):
        agent = make_agent(Config(pixels=True, pixel_shift=shift, hidden_sizes=(16, 16)), OBS, 1)
        state = agent.init(jax.random.PRNGKey(0))
        _, info = jax.jit(agent.update)(jax.random.PRNGKey(1), state, batch)
        assert np.isfinite(float(info.critic_loss)) and np.isfinite(float(info.actor_loss))
        infos.append(float(info.critic_loss))
    assert infos[0] != infos[1]
