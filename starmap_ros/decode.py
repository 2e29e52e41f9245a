"""Decoding the StarMap network output: peaks of the starmap channel and the values read at them.

The output is a (5, H, W) array on the network's output grid (64 x 64 in the paper, smaller presets allowed):
channel 0 the starmap heatmap, 1-3 the canonical (CanView) coordinates, 4 the depth in crop-side units
(positive toward the camera). A peak at grid column c, row r with depth d lifts to the view-frame point
(c / W, (H - r) / H, d), all three in crop-side units (DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_CHANNELS = 5


@dataclass(frozen=True)
class Keypoints:
    """Decoded keypoints of one crop, sorted by score (highest first).

    rows, cols: (N,) int grid cells; scores: (N,) starmap values; canview: (N, 3) canonical coordinates;
    depth: (N,) crop-side units; points: (N, 3) lifted view-frame points; grid_shape: (H, W).
    """

    rows: np.ndarray
    cols: np.ndarray
    scores: np.ndarray
    canview: np.ndarray
    depth: np.ndarray
    points: np.ndarray
    grid_shape: tuple[int, int]

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    @property
    def grid_xy(self) -> np.ndarray:
        """(N, 2) float grid coordinates, x = column, y = row."""
        return np.stack([self.cols, self.rows], axis=1).astype(np.float64)

    def subset(self, index) -> Keypoints:
        """The keypoints selected by a boolean mask or an index array."""
        return Keypoints(self.rows[index], self.cols[index], self.scores[index], self.canview[index],
                         self.depth[index], self.points[index], self.grid_shape)


def find_peaks(heatmap: np.ndarray, threshold: float, max_peaks: int | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local maxima of a (H, W) heatmap over the 8-neighbourhood with value > ``threshold``.

    Returns (rows, cols, scores), sorted by score descending, ties in raster order (row-major). Border pixels
    may be peaks: outside the map counts as -inf. Plateaus are resolved deterministically: a pixel is a peak
    when it is >= all 8 neighbours and strictly > those that come before it in raster order (up-left, up,
    up-right, left), so of a run of equal maxima only its first pixel in raster order is kept. NaN values never
    become peaks (and do not block their neighbours). ``max_peaks`` keeps only the highest ones.
    """
    h = np.asarray(heatmap)
    if h.ndim != 2:
        raise ValueError(f"find_peaks: heatmap must be 2-D (H, W), got shape {h.shape}")
    if not np.isfinite(threshold):
        raise ValueError(f"find_peaks: threshold must be finite, got {threshold}")
    values = np.where(np.isnan(h), -np.inf, h).astype(np.float64, copy=False)
    padded = np.pad(values, 1, mode="constant", constant_values=-np.inf)
    center = padded[1:-1, 1:-1]
    is_peak = center > threshold
    height, width = values.shape
    for dr, dc in ((-1, -1), (-1, 0), (-1, 1), (0, -1)):
        neighbour = padded[1 + dr:1 + dr + height, 1 + dc:1 + dc + width]
        is_peak &= center > neighbour
    for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
        neighbour = padded[1 + dr:1 + dr + height, 1 + dc:1 + dc + width]
        is_peak &= center >= neighbour
    rows, cols = np.nonzero(is_peak)
    scores = values[rows, cols]
    order = np.argsort(-scores, kind="stable")
    if max_peaks is not None:
        order = order[: int(max_peaks)]
    return rows[order], cols[order], scores[order]


def lift_to_view(rows, cols, depth, grid_shape) -> np.ndarray:
    """Lift grid peaks to view-frame points (c / W, (H - r) / H, d), (N, 3), crop-side units."""
    height, width = grid_shape
    rows = np.asarray(rows, dtype=np.float64)
    cols = np.asarray(cols, dtype=np.float64)
    return np.stack([cols / width, (height - rows) / height, np.asarray(depth, dtype=np.float64)], axis=1)


def validate_output(output: np.ndarray) -> np.ndarray:
    """Check a single-crop network output is (5, H, W); returns it as an ndarray."""
    out = np.asarray(output)
    if out.ndim != 3 or out.shape[0] != NUM_CHANNELS:
        raise ValueError(f"network output must be ({NUM_CHANNELS}, H, W) for one crop, got shape {out.shape}")
    return out


def decode(output: np.ndarray, threshold: float = 0.05, max_peaks: int | None = None) -> Keypoints:
    """Keypoints of one crop's (5, H, W) output: peaks of channel 0 and channels 1-4 read at each peak.

    Peaks whose canview or depth values are not finite are dropped (a broken output must not poison the
    viewpoint solve).
    """
    out = validate_output(output)
    rows, cols, scores = find_peaks(out[0], threshold, max_peaks)
    canview = out[1:4, rows, cols].T.astype(np.float64)
    depth = out[4, rows, cols].astype(np.float64)
    finite = np.all(np.isfinite(canview), axis=1) & np.isfinite(depth)
    grid_shape = (int(out.shape[1]), int(out.shape[2]))
    keypoints = Keypoints(rows.astype(np.int64), cols.astype(np.int64), scores, canview.reshape(-1, 3), depth,
                          lift_to_view(rows, cols, depth, grid_shape), grid_shape)
    return keypoints if finite.all() else keypoints.subset(finite)
