"""Procedural images: the renderer's texture pool and random backgrounds (noise, stripes, checker, gradients).

Textures are tinted by a part's colour in the renderer (TinyRenderer multiplies texture and colour), so the
pool holds bright, mostly neutral patterns; it is generated from a fixed seed, identical in every process, so
samples stay deterministic whichever worker renders them. Backgrounds are drawn per sample from the
sample's own random generator. All images are uint8 RGB, shape (H, W, 3).
"""

from __future__ import annotations

import cv2
import numpy as np

from training.synthetic.instance import TEXTURE_COUNT

TEXTURE_SEED = 20180908  # fixed: the pool must be the same in every process
TEXTURE_SIZE = 128


def value_noise(rng: np.random.Generator, height: int, width: int, octaves: int = 4,
                base: int = 4) -> np.ndarray:
    """Smooth fractal noise in [0, 1], (H, W) float32: upsampled random grids of doubling resolution."""
    total = np.zeros((height, width), np.float32)
    weight, norm = 1.0, 0.0
    for k in range(octaves):
        cells = base * 2**k
        grid = rng.random((cells, cells)).astype(np.float32)
        total += weight * cv2.resize(grid, (width, height), interpolation=cv2.INTER_CUBIC)
        norm += weight
        weight *= 0.5
    return np.clip(total / norm, 0.0, 1.0)


def stripes(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Sinusoidal or hard stripes in [0, 1] at a random angle and period, (H, W) float32."""
    angle, period = rng.uniform(0, np.pi), rng.uniform(4, 40)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    phase = (xx * np.cos(angle) + yy * np.sin(angle)) * (2 * np.pi / period)
    wave = 0.5 + 0.5 * np.sin(phase)
    return (wave > 0.5).astype(np.float32) if rng.random() < 0.5 else wave


def checker(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A checkerboard in {0, 1} with a random cell size and offset, (H, W) float32."""
    cell = int(rng.integers(4, 40))
    oy, ox = rng.integers(0, cell, size=2)
    yy, xx = np.mgrid[0:height, 0:width]
    return (((yy + oy) // cell + (xx + ox) // cell) % 2).astype(np.float32)


def gradient(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A linear or radial ramp in [0, 1], (H, W) float32."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    if rng.random() < 0.5:
        angle = rng.uniform(0, 2 * np.pi)
        ramp = xx * np.cos(angle) + yy * np.sin(angle)
    else:
        cy, cx = rng.uniform(0, height), rng.uniform(0, width)
        ramp = np.hypot(yy - cy, xx - cx)
    return (ramp - ramp.min()) / max(float(np.ptp(ramp)), 1e-6)


def wood(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Grain-like bands: stripes warped by noise, in [0, 1], (H, W) float32."""
    yy = np.mgrid[0:height, 0:width][0].astype(np.float32)
    warp = value_noise(rng, height, width, octaves=3, base=3) * rng.uniform(10, 40)
    return 0.5 + 0.5 * np.sin((yy + warp) * (2 * np.pi / rng.uniform(5, 16)))


PATTERNS = (value_noise, stripes, checker, gradient, wood)


def _colorize(rng: np.random.Generator, pattern: np.ndarray, low: float, high: float) -> np.ndarray:
    """Map a [0, 1] pattern between two random colours whose brightness lies in [low, high]."""
    a = rng.uniform(low, high, size=3)
    b = rng.uniform(low, high, size=3)
    # A 256-entry colour table indexed by the quantised pattern: far cheaper than float maths per pixel.
    table = np.clip((a + np.linspace(0.0, 1.0, 256)[:, None] * (b - a)) * 255.0, 0, 255).astype(np.uint8)
    index = np.clip(pattern * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return table[index]


def texture_pool(count: int = TEXTURE_COUNT, size: int = TEXTURE_SIZE) -> list[np.ndarray]:
    """The renderer's textures: index 0 plain white, then bright patterns (noise, stripes, checker, ...)."""
    rng = np.random.default_rng(TEXTURE_SEED)
    pool = [np.full((size, size, 3), 255, np.uint8)]
    for i in range(1, count):
        pattern = PATTERNS[(i - 1) % len(PATTERNS)](rng, size, size)
        gray = rng.random() < 0.7  # mostly neutral, so the part colour dominates
        low, high = rng.uniform(0.45, 0.75), 1.0
        image = _colorize(rng, pattern, low, high)
        if gray:
            image = np.repeat(image.mean(axis=2, keepdims=True), 3, axis=2).astype(np.uint8)
        pool.append(image)
    return pool


def random_background(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A random procedural background (H, W, 3) uint8: one or two blended patterns, maybe blurred."""
    first = PATTERNS[int(rng.integers(len(PATTERNS)))](rng, height, width)
    image = _colorize(rng, first, 0.05, 0.95)
    if rng.random() < 0.5:
        second = PATTERNS[int(rng.integers(len(PATTERNS)))](rng, height, width)
        alpha = rng.uniform(0.2, 0.6)
        image = cv2.addWeighted(image, 1 - alpha, _colorize(rng, second, 0.05, 0.95), alpha, 0.0)
    if rng.random() < 0.4:
        image = cv2.GaussianBlur(image, (0, 0), rng.uniform(0.8, 3.0))
    return image
