"""Decoding the StarMap network output: peaks of the starmap channel and the values read at them.

The output is a (5, H, W) array on the network's output grid (64 x 64 in the paper, smaller presets allowed):
channel 0 the starmap heatmap, 1-3 the canonical (CanView) coordinates, 4 the depth in crop-side units
(positive toward the camera). A peak at grid column c, row r with depth d lifts to the view-frame point
(c / W, (H - r) / H, d), all three in crop-side units (DESIGN.md).

Where the values are read (``read``): "peak" (the default, the paper's rule) takes channels 1-4 at the peak cell;
"neighbourhood" takes their average over the peak's 3 x 3 neighbourhood weighted by the starmap score
(negative scores count 0; cells outside the grid are left out), which suits a network trained on dense surface
targets (``training.dense_targets``): a peak one cell off still reads trained values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NUM_CHANNELS = 5
READ_MODES = ("peak", "neighbourhood")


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


_BEFORE = ((-1, -1), (-1, 0), (-1, 1), (0, -1))  # neighbours earlier in raster order: strictly greater
_AFTER = ((0, 1), (1, -1), (1, 0), (1, 1))  # later ones: greater or equal


def _float32_threshold(threshold: float) -> np.float32:
    """The float32 t with (x > t) == (float(x) > threshold) for every float32 x (rounds toward -inf), so
    float32 maps are compared in their own type without changing the float64 rule."""
    largest = float(np.finfo(np.float32).max)
    if threshold >= largest:  # only +inf exceeds it
        return np.float32(largest)
    if threshold <= -largest:  # everything but -inf exceeds it
        return np.float32(-np.inf)
    t = np.float32(threshold)
    return np.nextafter(t, np.float32(-np.inf)) if float(t) > threshold else t


def _peak_mask(maps: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """(values, is_peak) of (N, H, W) maps: values with NaN and inf as -inf (float32 maps stay float32), and the
    ``find_peaks`` rule applied to every map at once."""
    values = maps if maps.dtype in (np.float32, np.float64) else maps.astype(np.float64)
    # NaN and +-inf are broken outputs, not confident peaks: treat them as "below everything".
    bad = ~np.isfinite(values)
    if bad.any():
        values = np.where(bad, -np.inf, values)
    count, height, width = values.shape
    padded = np.full((count, height + 2, width + 2), -np.inf, dtype=values.dtype)
    padded[:, 1:-1, 1:-1] = values
    is_peak = values > (_float32_threshold(threshold) if values.dtype == np.float32 else threshold)
    for dr, dc in _BEFORE:
        is_peak &= values > padded[:, 1 + dr:1 + dr + height, 1 + dc:1 + dc + width]
    for dr, dc in _AFTER:
        is_peak &= values >= padded[:, 1 + dr:1 + dr + height, 1 + dc:1 + dc + width]
    return values, is_peak


def _sorted_peaks(maps: np.ndarray, threshold: float, max_peaks: int | None):
    """Peaks of all (N, H, W) maps: (map index, rows, cols, scores float64), grouped by map in order, each
    map's peaks by score descending with ties in raster order, at most ``max_peaks`` per map."""
    values, is_peak = _peak_mask(maps, threshold)
    which, rows, cols = np.nonzero(is_peak)
    scores = values[which, rows, cols].astype(np.float64)
    order = np.lexsort((np.arange(which.size), -scores, which))  # map, then score desc, then raster order
    which, rows, cols, scores = which[order], rows[order], cols[order], scores[order]
    if max_peaks is not None and which.size:
        starts = np.searchsorted(which, which)  # first position of each peak's map
        keep = np.arange(which.size) - starts < int(max_peaks)
        which, rows, cols, scores = which[keep], rows[keep], cols[keep], scores[keep]
    return which, rows, cols, scores


def _check_threshold(threshold) -> None:
    if not np.isfinite(threshold):
        raise ValueError(f"find_peaks: threshold must be finite, got {threshold}")


def find_peaks(heatmap: np.ndarray, threshold: float, max_peaks: int | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local maxima of a (H, W) heatmap over the 8-neighbourhood with value > ``threshold``.

    Returns (rows, cols, scores), sorted by score descending, ties in raster order (row-major). Border pixels
    may be peaks: outside the map counts as -inf. Plateaus are resolved deterministically: a pixel is a peak
    when it is >= all 8 neighbours and strictly > those that come before it in raster order (up-left, up,
    up-right, left), so of a run of equal maxima only its first pixel in raster order is kept. NaN and
    infinite values never become peaks (and do not block their neighbours). ``max_peaks`` keeps only the highest ones.
    """
    h = np.asarray(heatmap)
    if h.ndim != 2:
        raise ValueError(f"find_peaks: heatmap must be 2-D (H, W), got shape {h.shape}")
    _check_threshold(threshold)
    _, rows, cols, scores = _sorted_peaks(h[None], threshold, max_peaks)
    return rows, cols, scores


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


def _read_at_peaks(outputs: np.ndarray, which, rows, cols):
    """canview (M, 3) and depth (M,) float64 read at the peaks, and the mask of the finite ones."""
    canview = outputs[which[:, None], np.array([1, 2, 3]), rows[:, None], cols[:, None]].astype(np.float64)
    depth = outputs[which, 4, rows, cols].astype(np.float64)
    finite = np.all(np.isfinite(canview), axis=1) & np.isfinite(depth)
    return canview.reshape(-1, 3), depth, finite


def _read_neighbourhood(outputs: np.ndarray, which, rows, cols):
    """``_read_at_peaks`` with channels 1-4 averaged over each peak's 3 x 3 cells, weighted by the score."""
    height, width = outputs.shape[2], outputs.shape[3]
    offsets = np.array([(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)])
    r = rows[:, None] + offsets[None, :, 0]  # (M, 9)
    c = cols[:, None] + offsets[None, :, 1]
    inside = (r >= 0) & (r < height) & (c >= 0) & (c < width)
    r, c = np.clip(r, 0, height - 1), np.clip(c, 0, width - 1)
    w = outputs[which[:, None], 0, r, c].astype(np.float64)
    w = np.where(inside & np.isfinite(w), np.maximum(w, 0.0), 0.0)
    w[:, 4] = np.where(w.sum(axis=1) > 0, w[:, 4], 1.0)  # all zero: the peak's own values
    values = outputs[which[:, None, None], np.arange(1, 5)[None, :, None], r[:, None, :], c[:, None, :]]
    values = values.astype(np.float64)  # (M, 4, 9)
    mean = np.einsum("mcn,mn->mc", np.where(w[:, None, :] > 0, values, 0.0), w) / w.sum(axis=1, keepdims=True)
    finite = np.all(np.isfinite(mean), axis=1)
    return mean[:, :3].reshape(-1, 3), mean[:, 3], finite


def decode_batch(outputs: np.ndarray, threshold: float = 0.05, max_peaks: int | None = None,
                 read: str = "peak") -> list[Keypoints]:
    """``decode`` of every crop of a (N, 5, H, W) batch, vectorised over the batch (the same result as
    ``[decode(o, threshold, max_peaks, read) for o in outputs]``, at a fraction of the per-crop cost)."""
    out = np.asarray(outputs)
    if out.ndim != 4 or out.shape[1] != NUM_CHANNELS:
        raise ValueError(f"network outputs must be (N, {NUM_CHANNELS}, H, W), got shape {out.shape}")
    _check_threshold(threshold)
    if read not in READ_MODES:
        raise ValueError(f"decode: read must be one of {READ_MODES}, got {read!r}")
    which, rows, cols, scores = _sorted_peaks(out[:, 0], threshold, max_peaks)
    reader = _read_at_peaks if read == "peak" else _read_neighbourhood
    canview, depth, finite = reader(out, which, rows, cols)
    if not finite.all():
        which, rows, cols, scores = which[finite], rows[finite], cols[finite], scores[finite]
        canview, depth = canview[finite], depth[finite]
    grid_shape = (int(out.shape[2]), int(out.shape[3]))
    rows, cols = rows.astype(np.int64), cols.astype(np.int64)
    points = lift_to_view(rows, cols, depth, grid_shape)
    bounds = np.searchsorted(which, np.arange(out.shape[0] + 1))
    return [Keypoints(rows[a:b], cols[a:b], scores[a:b], canview[a:b], depth[a:b], points[a:b], grid_shape)
            for a, b in zip(bounds[:-1], bounds[1:])]


def decode(output: np.ndarray, threshold: float = 0.05, max_peaks: int | None = None,
           read: str = "peak") -> Keypoints:
    """Keypoints of one crop's (5, H, W) output: peaks of channel 0 and channels 1-4 read at each peak
    (``read`` "peak") or around it ("neighbourhood", module docstring).

    Peaks whose canview or depth values are not finite are dropped (a broken output must not poison the
    viewpoint solve).
    """
    out = validate_output(output)
    return decode_batch(out[None], threshold, max_peaks, read)[0]
