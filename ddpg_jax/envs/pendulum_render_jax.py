"""Gymnasium's ``Pendulum-v1`` frame drawn in JAX, then grayscale ``SIZE`` x ``SIZE``: the
pixel observation's frame (``pixel_format``) as ``PixelFrames`` makes it from
``render()``, but as a pure function of ``(θ, u)`` for loops under ``jit`` and ``vmap``.

Reference: Gymnasium 1.4.0, ``PendulumEnv.render`` (pygame): a 500 x 500 white surface,
scale 500 / 4.4 pixels per metre, the rod a polygon of length 1 and width 0.2 rotated by
θ + π/2 about the centre in (204, 77, 77), drawn by ``gfxdraw.aapolygon`` then
``filled_polygon`` on vertices truncated to integers; a disc of radius 11 at the pivot and
at the rod's end (``aacircle`` then ``filled_circle``); the torque arrow
(``assets/clockwise.png``, scaled by ``smoothscale`` to ``int(scale |u| / 2)`` pixels
square, mirrored where ``u > 0``, alpha-blended at the centre; none after a reset); the
black axle of radius 5; then the surface flipped upside down. ``PixelFrames`` converts
it to grayscale (Pillow's ``L``: ``(19595 R + 38470 G + 7471 B + 2^15) >> 16``) and
resizes it with Pillow's ``BILINEAR`` filter, whose fixed-point arithmetic
(``resize_coeffs``, two passes rounded to uint8) is reproduced here bit for bit.

The drawing is coverage-based on pixel centres at integer coordinates (gfxdraw's): 1
inside the shape (the polygon on its integer vertices, a disc where ``d² <= r² + r``,
``filled_circle``'s rule) and, outside, ``1 - distance`` measured as gfxdraw's
antialiased lines and circles measure it (along the line's minor axis; radially), so
the fringe matches Wu's lines up to their 8-bit weights. Colours are mixed in grayscale.
The arrow's alpha for every size is taken once from pygame itself (``arrow_table``), so
it is pygame's ``smoothscale``; its blend is pygame's ``d + ((-d·a) >> 8)``. What is left
between this frame and Gymnasium's is measured in ``docs/many-seeds.md`` (pixels).
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.pixel_format import SIZE

SCREEN = 500
BOUND = 2.2
SCALE = SCREEN / (BOUND * 2)
OFFSET = SCREEN // 2
ROD_LENGTH = 1 * SCALE
ROD_WIDTH = 0.2 * SCALE
DISC_RADIUS = int(ROD_WIDTH / 2)
AXLE_RADIUS = int(0.05 * SCALE)
ROD_RGB = (204, 77, 77)
MAX_TORQUE = 2.0
ARROW_MAX = int(SCALE * MAX_TORQUE / 2)  # the arrow's largest side, in pixels
# Everything drawn lies within the rod's reach (plus its end disc and fringe) of the
# centre: the window drawn, the rest of the surface stays white.
WINDOW_LO = OFFSET - 132
WINDOW = 264
ROTATE_EPSILON = 1e-6  # pygame's Vector2 epsilon: rotations this close to a quarter turn are exact
# π/2 split Cody-Waite style (as ``pendulum_jax``'s 2π), so θ - kπ/2 loses nothing in float32.
_HALF_PI_HI = 1.5703125
_HALF_PI_LO = math.pi / 2 - _HALF_PI_HI
PRECISION_BITS = 32 - 8 - 2  # Pillow's fixed point for 8-bit resampling


def gray(rgb) -> int:
    """Pillow's ``L`` of one 8-bit RGB colour."""
    r, g, b = rgb
    return (r * 19595 + g * 38470 + b * 7471 + 0x8000) >> 16


ROD_GRAY = gray(ROD_RGB)


def resize_coeffs(in_size: int, out_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Pillow's ``BILINEAR`` resampling of one axis, as its ``precompute_coeffs`` and
    ``normalize_coeffs_8bpc`` compute it (``libImaging/Resample.c``).

    Returns:
      ``(first [out_size] int32, weights [out_size, taps] int32)``: output ``i`` is
      ``clip8(2^21 + Σ_k in[first_i + k] · weights[i, k])``; weights past an output's
      support are 0 (and ``first_i + k`` stays inside the input).
    """
    scale = in_size / out_size
    filterscale = max(scale, 1.0)
    support = 1.0 * filterscale
    taps = int(math.ceil(support)) * 2 + 1
    first = np.zeros(out_size, np.int32)
    weights = np.zeros((out_size, taps), np.int64)
    for i in range(out_size):
        center = (i + 0.5) * scale
        xmin = max(int(center - support + 0.5), 0)
        xmax = min(int(center + support + 0.5), in_size) - xmin
        w = [max(0.0, 1.0 - abs((x + xmin - center + 0.5) / filterscale)) for x in range(xmax)]
        total = sum(w)
        k = [v / total for v in w] if total else w
        first[i] = min(xmin, in_size - taps)
        shift = xmin - first[i]
        for x, v in enumerate(k):
            weights[i, shift + x] = int(0.5 + v * (1 << PRECISION_BITS))
    return first, weights.astype(np.int32)


def _resample(img, first, weights, axis):
    """One of Pillow's 8-bit passes along ``axis`` of ``img`` (int32 in [0, 255])."""
    idx = first[:, None] + np.arange(weights.shape[1])[None, :]  # [out, taps]
    taken = jnp.take(img, jnp.asarray(idx), axis=axis)  # axis -> (out, taps)
    w = jnp.asarray(weights)
    acc = jnp.einsum("yok,ok->yo" if axis == 1 else "okx,ok->ox", taken, w)
    acc = acc + (1 << (PRECISION_BITS - 1))
    return jnp.clip(acc >> PRECISION_BITS, 0, 255)


def _resample_np(img, first, weights):
    """``_resample``'s horizontal pass in NumPy (of a constant image, at build time)."""
    idx = first[:, None] + np.arange(weights.shape[1])[None, :]
    acc = np.einsum("yok,ok->yo", img[:, idx], weights.astype(np.int64)) + (1 << (PRECISION_BITS - 1))
    return np.clip(acc >> PRECISION_BITS, 0, 255).astype(np.int32)


def _pygame():
    """pygame, with SDL's dummy video driver (no display is needed)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    import pygame
    from pygame import gfxdraw

    return pygame, gfxdraw


def arrow_table() -> np.ndarray:
    """``[2, ARROW_MAX + 1, ARROW_MAX + 1, ARROW_MAX + 1]`` uint8: the arrow's alpha as
    pygame blits it, by (``u > 0``, side ``s``), ``[row, column]`` from its top-left corner
    on the surface before the final flip (zero past ``s``). Made by pygame, once."""
    import gymnasium.envs.classic_control.pendulum as pendulum_module

    pygame, _ = _pygame()
    path = os.path.join(os.path.dirname(pendulum_module.__file__), "assets", "clockwise.png")
    img = pygame.image.load(path)
    n = ARROW_MAX + 1
    table = np.zeros((2, n, n, n), np.uint8)
    for s in range(1, n):
        scaled = pygame.transform.smoothscale(img, (s, s))
        for flip in (0, 1):
            tile = pygame.transform.flip(scaled, bool(flip), True)
            table[flip, s, :s, :s] = np.asarray(pygame.surfarray.pixels_alpha(tile)).T
    return table


def disc_stamp(radius: int, rgb) -> np.ndarray:
    """``[2r + 1, 2r + 1]`` float32 in [0, 1]: how far gfxdraw's ``aacircle`` then
    ``filled_circle`` of ``radius`` move each white pixel towards ``rgb`` (by its gray),
    centred. Made by pygame, once: the discs are drawn at integer centres, so each is
    this stamp."""
    pygame, gfxdraw = _pygame()
    n = 2 * radius + 1
    surf = pygame.Surface((n + 2, n + 2))
    surf.fill((255, 255, 255))
    gfxdraw.aacircle(surf, radius + 1, radius + 1, radius, rgb)
    gfxdraw.filled_circle(surf, radius + 1, radius + 1, radius, rgb)
    rgb_px = np.asarray(pygame.surfarray.pixels3d(surf)).transpose(1, 0, 2)[1:-1, 1:-1]
    level = np.vectorize(lambda r, g, b: gray((r, g, b)))(*np.moveaxis(rgb_px.astype(np.int64), -1, 0))
    return ((255 - level) / (255 - gray(rgb))).astype(np.float32)


def _filled_rows(py, px, verts):
    """SDL_gfx's ``filledPolygon`` scanline rule on integer ``verts [4, 2]`` (a convex
    polygon: each row crosses two edges or none): 1 where the row's span covers the
    pixel, in its 16.16 fixed point and rounding."""
    vx, vy = verts[:, 0].astype(jnp.int32), verts[:, 1].astype(jnp.int32)
    x_a, y_a = jnp.roll(vx, 1), jnp.roll(vy, 1)  # edge i runs from vertex i-1 to i
    down = y_a < vy
    y1, y2 = jnp.where(down, y_a, vy), jnp.where(down, vy, y_a)
    x1, x2 = jnp.where(down, x_a, vx), jnp.where(down, vx, x_a)
    maxy = jnp.max(vy)
    y = py[:, :1].astype(jnp.int32)  # [rows, 1]
    hits = ((y >= y1) & (y < y2)) | ((y == maxy) & (y > y1) & (y <= y2))  # [rows, 4]
    hits = hits & (y1 != y2)
    span = jnp.maximum(y2 - y1, 1)
    ints = ((65536 * (y - y1)) // span) * (x2 - x1) + 65536 * x1
    big = jnp.int32(2**30)
    lo = jnp.min(jnp.where(hits, ints, big), axis=1, keepdims=True) + 1
    hi = jnp.max(jnp.where(hits, ints, -big), axis=1, keepdims=True) - 1
    xa = (lo >> 16) + ((lo & 32768) >> 15)
    xb = (hi >> 16) + ((hi & 32768) >> 15)
    x = px.astype(jnp.int32)
    rows_hit = jnp.sum(hits, axis=1, keepdims=True) >= 2
    return ((x >= xa) & (x <= xb) & rows_hit).astype(jnp.float32)


def _coverage_polygon(px, py, verts):
    """gfxdraw's rod: 1 where ``filled_polygon`` fills (``_filled_rows``), else ``1 -``
    the largest distance outside an edge along that edge's minor axis (the fringe of
    ``aapolygon``'s Wu lines)."""
    nxt = jnp.roll(verts, -1, axis=0)
    e = nxt - verts  # [4, 2]
    area = jnp.sum(verts[:, 0] * nxt[:, 1] - nxt[:, 0] * verts[:, 1])
    orient = jnp.where(area >= 0, 1.0, -1.0)
    major = jnp.maximum(jnp.maximum(jnp.abs(e[:, 0]), jnp.abs(e[:, 1])), 1.0)
    # outside_i = -orient (e_x (y - v_y) - e_y (x - v_x)) / major, > 0 outside edge i
    ax, ay = orient * e[:, 1] / major, -orient * e[:, 0] / major
    c0 = -(ax * verts[:, 0] + ay * verts[:, 1])
    outside = functools.reduce(jnp.maximum, [ax[i] * px + ay[i] * py + c0[i] for i in range(4)])
    fringe = jnp.clip(1.0 - outside, 0.0, 1.0)
    return jnp.maximum(fringe, _filled_rows(py, px, verts))


def _rotation(theta):
    """``(cos, sin)`` of ``θ + π/2`` as pygame's ``Vector2.rotate_rad`` takes them: exact
    within its epsilon of a quarter turn; else ``-sin θ`` and ``cos θ`` (no rounding of
    ``θ + π/2`` in float32)."""
    k = jnp.round(theta / (math.pi / 2))
    rest = (theta - k * _HALF_PI_HI) - k * _HALF_PI_LO
    quarter = (k.astype(jnp.int32) + 1) % 4
    snap_c = jnp.asarray([1.0, 0.0, -1.0, 0.0], jnp.float32)[quarter]
    snap_s = jnp.asarray([0.0, 1.0, 0.0, -1.0], jnp.float32)[quarter]
    snap = jnp.abs(rest) < ROTATE_EPSILON
    return jnp.where(snap, snap_c, -jnp.sin(theta)), jnp.where(snap, snap_s, jnp.cos(theta))


def _stamp(stamp, cx, cy):
    """``stamp`` centred at surface ``(cx, cy)`` in a zero window."""
    r = stamp.shape[0] // 2
    at = (jnp.asarray(cy, jnp.int32) - r - WINDOW_LO, jnp.asarray(cx, jnp.int32) - r - WINDOW_LO)
    return jax.lax.dynamic_update_slice(jnp.zeros((WINDOW, WINDOW), jnp.float32), stamp, at)


class Renderer(NamedTuple):
    """``frame(theta, u, arrow) -> [size, size] uint8``: the grayscale frame of the
    pendulum at ``theta`` (``[]``, radians from upright) after torque ``u`` (``[]``, N·m,
    within ±2); ``arrow`` false draws no arrow (Gymnasium's frame after a reset).
    ``full(theta, u, arrow) -> [500, 500] uint8``: the grayscale surface before the resize."""

    frame: Callable[[Any, Any, Any], jax.Array]
    full: Callable[[Any, Any, Any], jax.Array]


def make_renderer(size: int = SIZE) -> Renderer:
    """The ``Renderer`` of the module docstring, for ``size`` x ``size`` frames."""
    table = jnp.asarray(arrow_table())
    disc = jnp.asarray(disc_stamp(DISC_RADIUS, ROD_RGB))
    axle = _stamp(jnp.asarray(disc_stamp(AXLE_RADIUS, (0, 0, 0))), OFFSET, OFFSET)
    pivot = _stamp(disc, OFFSET, OFFSET)
    first, weights = resize_coeffs(SCREEN, size)
    coords = jnp.arange(WINDOW_LO, WINDOW_LO + WINDOW, dtype=jnp.float32)
    py, px = jnp.meshgrid(coords, coords, indexing="ij")  # the window, surface coordinates
    local = jnp.asarray([(0.0, -ROD_WIDTH / 2), (0.0, ROD_WIDTH / 2),
                         (ROD_LENGTH, ROD_WIDTH / 2), (ROD_LENGTH, -ROD_WIDTH / 2)], jnp.float32)

    white_side = jnp.full((WINDOW, WINDOW_LO), 255, jnp.int32)
    white_rows = jnp.asarray(_resample_np(np.full((SCREEN, SCREEN), 255, np.int64), first, weights))

    def window(theta, u, arrow):
        """``[WINDOW, WINDOW]`` int32: the grayscale levels of the surface's window."""
        c, s = _rotation(jnp.asarray(theta, jnp.float32))
        verts = jnp.floor(jnp.stack([local[:, 0] * c - local[:, 1] * s,
                                     local[:, 0] * s + local[:, 1] * c], -1) + OFFSET)
        end = jnp.floor(jnp.stack([ROD_LENGTH * c, ROD_LENGTH * s]) + OFFSET)
        rod = _coverage_polygon(px, py, verts)
        for over in (pivot, _stamp(disc, end[0], end[1])):  # each disc blends over the rod
            rod = rod + (1.0 - rod) * over
        level = jnp.round(255.0 + (ROD_GRAY - 255.0) * rod).astype(jnp.int32)
        side = jnp.where(arrow, jnp.floor(SCALE * jnp.abs(u) / 2), 0).astype(jnp.int32)
        tile = table[(u > 0).astype(jnp.int32), jnp.clip(side, 0, ARROW_MAX)].astype(jnp.int32)
        corner = OFFSET - side // 2 - WINDOW_LO
        alpha = jax.lax.dynamic_update_slice(jnp.zeros((WINDOW, WINDOW), jnp.int32), tile,
                                             (corner, corner))
        level = level + ((-level * alpha) >> 8)
        level = jnp.round(level * (1.0 - axle)).astype(jnp.int32)
        return jnp.flip(level, axis=0)  # the window, upside down as the surface is

    def render_full(theta, u, arrow):
        surface = jnp.full((SCREEN, SCREEN), 255, jnp.int32)
        surface = jax.lax.dynamic_update_slice(surface, window(theta, u, arrow), (WINDOW_LO, WINDOW_LO))
        return surface.astype(jnp.uint8)

    def render(theta, u, arrow):
        # Only the window's rows differ from white's after the horizontal pass; the
        # barrier keeps XLA from drawing the window again for each tap of the resize.
        drawn = jax.lax.optimization_barrier(window(theta, u, arrow))
        strip = jnp.concatenate([white_side, drawn, white_side], axis=1)  # [WINDOW, SCREEN]
        rows = jax.lax.dynamic_update_slice(white_rows, _resample(strip, first, weights, axis=1),
                                            (WINDOW_LO, 0))
        return _resample(rows, first, weights, axis=0).astype(jnp.uint8)

    return Renderer(render, render_full)
