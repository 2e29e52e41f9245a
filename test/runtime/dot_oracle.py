"""A ground-truth "network" for pipeline tests: it reads coloured keypoint dots in each crop and returns the
exact 5-channel map that an ideal StarMap network would output for that crop.

Scene: an object's canonical keypoints (canonical units) posed in a real camera's optical frame (x right,
y down, z forward), projected with K and drawn as small anti-aliased dots on black, keypoint i in colour
(255, green_i, 0). Bilinear resampling on black scales red and green alike, so a crop pixel's green / red
ratio still names its keypoint.

Oracle: for each crop it finds the dots (intensity-weighted centroids, crop px) and solves the object's pose
in the crop's camera: a pinhole with the crop's focal length (crop px) and its principal point at the crop
centre, which is what a network trained on centred views assumes, and exactly true of a perspective crop.
It then writes, on the output grid: a Gaussian of peak 1 at each dot, the keypoint's canonical xyz and its
depth relative to the object ((z_centre - z_i) * focal / z_centre / crop size, crop-side units, positive
toward the camera) at the dot's rounded cell (DESIGN.md channel layout). Nothing in it uses the crop's
transform except the focal length, so a wrong homography or a wrong R_v in the pipeline shows up as a wrong
orientation.
"""

from __future__ import annotations

import cv2
import numpy as np

from starmap_ros.core.crop import crop_to_grid
from starmap_ros.runtime.model_spec import ModelSpec

# An asymmetric spread of canonical keypoints (canonical units, largest side 1).
KEYPOINTS = np.array([
    [-0.45, -0.3, -0.5], [0.45, -0.3, -0.5], [0.45, 0.3, -0.5], [-0.45, 0.3, -0.5],
    [-0.45, -0.3, 0.2], [0.45, -0.3, 0.2], [0.45, 0.3, 0.5], [-0.45, 0.3, 0.5],
    [0.0, -0.3, 0.45], [0.2, 0.0, -0.5], [-0.25, 0.3, 0.0], [0.45, 0.05, 0.0],
    [0.27, 0.18, 0.02], [-0.19, -0.27, -0.12], [-0.08, -0.27, -0.45], [0.45, 0.09, -0.27],
    [-0.06, 0.28, 0.4], [0.31, -0.06, -0.01], [0.16, -0.26, 0.06], [-0.21, 0.23, -0.44],
])
GREEN_BASE, GREEN_STEP = 30.0, 10.0  # up to 20 keypoints below green 255
MIN_RED = 60  # crop pixels darker than this are background or a dot's faint rim


def dot_colour(index: int) -> tuple[int, int, int]:
    return 255, int(GREEN_BASE + GREEN_STEP * index), 0


def project(camera_matrix, points_optical) -> np.ndarray:
    """(N, 3) optical-frame points -> (N, 2) pixels."""
    p = np.asarray(points_optical, dtype=np.float64) @ np.asarray(camera_matrix, dtype=np.float64).T
    return p[:, :2] / p[:, 2:]


def pose_points(rotation_optical, translation, keypoints=KEYPOINTS) -> np.ndarray:
    """Canonical keypoints (K, 3) placed in the optical frame: R q + t."""
    return np.asarray(keypoints) @ np.asarray(rotation_optical).T + np.asarray(translation)


def draw_dots(image: np.ndarray, pixels: np.ndarray, radius: float = 1.6) -> None:
    """Draw dot i at pixels[i] (sub-pixel, anti-aliased) in dot_colour(i), in place."""
    for i, (x, y) in enumerate(np.asarray(pixels)):
        cv2.circle(image, (int(round(x * 16)), int(round(y * 16))), int(round(radius * 16)), dot_colour(i), -1,
                   cv2.LINE_AA, shift=4)


def box_around(pixels: np.ndarray, margin: float = 3.0) -> list[float]:
    """A detector-like box (x_min, y_min, x_max, y_max) around the dots."""
    lo, hi = np.min(pixels, axis=0) - margin, np.max(pixels, axis=0) + margin
    return [float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])]


def find_dots(crop: np.ndarray, count: int) -> dict[int, np.ndarray]:
    """{keypoint index: centroid (x, y) crop px} of the dots in an RGB crop (S, S, 3) float 0-255."""
    red, green = crop[:, :, 0], crop[:, :, 1]
    ids = np.rint((255.0 * green / np.maximum(red, 1.0) - GREEN_BASE) / GREEN_STEP).astype(int)
    rows, cols = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
    found = {}
    for i in range(count):
        mask = (red > MIN_RED) & (ids == i)
        if mask.sum() >= 3:
            w = red[mask]
            found[i] = np.array([(cols[mask] * w).sum(), (rows[mask] * w).sum()]) / w.sum()
    return found


class DotOracle:
    """A model runner (``spec`` + ``run``) answering from the dots in each crop. ``crop_focals``: the focal
    length of each crop of the next ``run`` in crop px (image focal x size / side)."""

    def __init__(self, input_size: int = 256, output_size: int = 64, keypoints=KEYPOINTS, sigma: float = 1.0):
        self.spec = ModelSpec(input_size, output_size)
        self.keypoints = np.asarray(keypoints, dtype=np.float64)
        self.sigma = sigma
        self.crop_focals: list[float] = []
        self.found: list[dict[int, np.ndarray]] = []

    def run(self, batch: np.ndarray) -> np.ndarray:
        mean = np.asarray(self.spec.mean, dtype=np.float64)[:, None, None]
        std = np.asarray(self.spec.std, dtype=np.float64)[:, None, None]
        if len(self.crop_focals) != len(batch):
            raise AssertionError(f"set crop_focals for the {len(batch)} crops first")
        crops = [((b * std + mean) * 255.0).transpose(1, 2, 0) for b in np.asarray(batch, dtype=np.float64)]
        self.found = [find_dots(c, len(self.keypoints)) for c in crops]
        return np.stack([self._render(found, f) for found, f in zip(self.found, self.crop_focals)])

    def _render(self, found: dict[int, np.ndarray], focal: float) -> np.ndarray:
        s, g = self.spec.input_size, self.spec.output_size
        out = np.zeros((5, g, g), dtype=np.float32)
        if len(found) < 4:
            return out
        index = sorted(found)
        image_points = np.array([found[i] for i in index])
        object_points = self.keypoints[index]
        k_crop = np.array([[focal, 0.0, (s - 1) / 2.0], [0.0, focal, (s - 1) / 2.0], [0.0, 0.0, 1.0]])
        ok, rvec, tvec = cv2.solvePnP(object_points, image_points, k_crop, None, flags=cv2.SOLVEPNP_SQPNP)
        assert ok, "the oracle's PnP failed"
        rvec, tvec = cv2.solvePnPRefineLM(object_points, image_points, k_crop, None, rvec, tvec)
        rotation = cv2.Rodrigues(rvec)[0]
        z = (object_points @ rotation.T + tvec.reshape(3))[:, 2]
        z_centre = float(tvec[2, 0])
        depth = (z_centre - z) * focal / z_centre / s
        cells = crop_to_grid(image_points, s, g)
        yy, xx = np.mgrid[0:g, 0:g]
        for q, cell, d in zip(object_points, cells, depth):
            out[0] = np.maximum(out[0], np.exp(-((xx - cell[0]) ** 2 + (yy - cell[1]) ** 2) / (2 * self.sigma**2)))
            c, r = int(round(cell[0])), int(round(cell[1]))
            if 0 <= r < g and 0 <= c < g:
                out[1:4, r, c] = q
                out[4, r, c] = d
        return out
