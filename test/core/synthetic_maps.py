"""Render a 5-channel StarMap output from the DESIGN.md conventions alone (no training code), for core tests."""

from __future__ import annotations

import numpy as np

from starmap_ros.core.geometry import rotation_from_viewpoint

# A chair-like spread of canonical keypoints (canonical units, largest side 1).
CANONICAL_KEYPOINTS = np.array([
    [-0.4, -0.4, -0.5], [0.4, -0.4, -0.5], [0.4, 0.4, -0.5], [-0.4, 0.4, -0.5],
    [-0.4, -0.4, 0.0], [0.4, -0.4, 0.0], [0.4, 0.4, 0.0], [-0.4, 0.4, 0.0],
    [-0.4, 0.4, 0.5], [0.4, 0.4, 0.5],
])


def render_output(azimuth: float, elevation: float, theta: float, grid: int = 64, scale: float = 0.55,
                  sigma: float = 1.0, keypoints: np.ndarray = CANONICAL_KEYPOINTS) -> np.ndarray:
    """(5, grid, grid) map of keypoints posed at the viewpoint (radians), object centred in the crop.

    View-frame point p = scale * R q + (0.5, 0.5, 0) in crop-side units; it sits at grid column p_x * W and
    row H - p_y * H (the inverse of the decoder's lifting); the depth channel holds p_z.
    """
    rotation = rotation_from_viewpoint(azimuth, elevation, theta)
    points = scale * keypoints @ rotation.T + np.array([0.5, 0.5, 0.0])
    out = np.zeros((5, grid, grid), dtype=np.float32)
    yy, xx = np.mgrid[0:grid, 0:grid]
    for q, p in zip(keypoints, points):
        col, row = p[0] * grid, grid - p[1] * grid
        gauss = np.exp(-((xx - col) ** 2 + (yy - row) ** 2) / (2 * sigma**2))
        out[0] = np.maximum(out[0], gauss)
        r, c = int(round(row)), int(round(col))
        if 0 <= r < grid and 0 <= c < grid:
            # The peak of the Gaussian lands on the rounded pixel, so the decoder reads these values there.
            out[1:4, r, c] = q
            out[4, r, c] = p[2]
    return out
