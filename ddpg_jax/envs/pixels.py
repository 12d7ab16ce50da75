"""Pixel observations: an environment seen through its rendered frames.

``pixels_id("Pendulum-v1")`` is ``"ddpg_jax/Pendulum-pixels-v1"``: the same task whose
observation is the last ``FRAMES`` rendered frames, grayscale, resized to ``SIZE`` x
``SIZE`` (bilinear), stacked on the last axis and flattened, float32 in [0, 1]:
``[SIZE * SIZE * FRAMES]`` (a ``[SIZE, SIZE, FRAMES]`` image, row-major). ``make_env``
registers such an id the first time it is asked for (``register_pixels``). A reset fills
the stack with its first frame. Evaluation metrics that read the observation (Pendulum's
upright share) do not apply, so the pixel id has none.
"""

from __future__ import annotations

import os
from collections import deque

import gymnasium as gym
import numpy as np
from PIL import Image

from ddpg_jax.pixel_format import FRAMES, SIZE, base_id, pixels_id  # noqa: F401 (envs.pixels_id)


class PixelFrames(gym.Wrapper):
    """Observations are the last ``FRAMES`` grayscale ``SIZE`` x ``SIZE`` frames (see the
    module docstring); the wrapped environment must render ``rgb_array``."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (SIZE * SIZE * FRAMES,), np.float32)
        self.frames: deque[np.ndarray] = deque(maxlen=FRAMES)

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        frame = self._frame()
        self.frames.extend([frame] * FRAMES)
        return self._observation(), info

    def step(self, action):
        _, reward, terminated, truncated, info = self.env.step(action)
        self.frames.append(self._frame())
        return self._observation(), reward, terminated, truncated, info

    def _frame(self) -> np.ndarray:
        rgb = Image.fromarray(np.asarray(self.env.render(), np.uint8))
        return np.asarray(rgb.convert("L").resize((SIZE, SIZE), Image.BILINEAR), np.float32) / 255.0

    def _observation(self) -> np.ndarray:
        return np.stack(self.frames, axis=-1).reshape(-1)


def register_pixels(env_id: str) -> None:
    """Registers ``env_id`` (a ``pixels_id``) with Gymnasium, if it is not yet."""
    base = base_id(env_id)
    if base is None or env_id in gym.registry:
        return
    spec = gym.spec(base)

    def make(render_mode=None, **kwargs):
        # The frames are the observation, so the environment renders rgb_array whatever
        # was asked; render() of the wrapper returns the same full-size frames. pygame's
        # SDL needs no display for them (without a driver it prints a harmless but
        # alarming "XDG_RUNTIME_DIR is invalid" line, as evaluation.render_video notes).
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        return PixelFrames(gym.make(base, render_mode="rgb_array", **kwargs).env)

    gym.register(env_id, entry_point=make, max_episode_steps=spec.max_episode_steps)
