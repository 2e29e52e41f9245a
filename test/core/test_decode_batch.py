"""The vectorised decoder: ``decode_batch`` and ``find_peaks`` against a plain per-map reference of the rule
(8-neighbourhood, strict before / non-strict after in raster order, NaN as -inf), and ``decode`` per crop."""

from __future__ import annotations

import numpy as np
import pytest

from starmap_ros.core.decode import _float32_threshold, decode, decode_batch, find_peaks


def reference_peaks(heatmap: np.ndarray, threshold: float, max_peaks=None):
    """The rule of find_peaks written pixel by pixel in float64."""
    values = np.where(np.isnan(heatmap), -np.inf, heatmap).astype(np.float64)
    height, width = values.shape
    found = []
    for r in range(height):
        for c in range(width):
            v = values[r, c]
            if not v > threshold:
                continue
            ok = True
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    rr, cc = r + dr, c + dc
                    if (dr, dc) == (0, 0) or not (0 <= rr < height and 0 <= cc < width):
                        continue
                    before = dr < 0 or (dr == 0 and dc < 0)
                    ok &= v > values[rr, cc] if before else v >= values[rr, cc]
            if ok:
                found.append((-v, r * width + c, r, c))
    found.sort()
    found = found[:max_peaks] if max_peaks is not None else found
    return (
        np.array([f[2] for f in found], int),
        np.array([f[3] for f in found], int),
        np.array([-f[0] for f in found]),
    )


def _maps(rng, count: int, grid: int, dtype) -> np.ndarray:
    """Maps with plateaus (values on a coarse lattice), NaNs and values at the threshold exactly."""
    maps = np.round(rng.uniform(0, 1, (count, grid, grid)) * 8) / 8
    maps[rng.random(maps.shape) < 0.03] = np.nan
    return maps.astype(dtype)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("max_peaks", [None, 3])
def test_find_peaks_matches_the_reference(dtype, max_peaks):
    rng = np.random.default_rng(1)
    for heatmap in _maps(rng, 6, 9, dtype):
        for threshold in (0.05, 0.25, 0.5, -1.0):
            got = find_peaks(heatmap, threshold, max_peaks)
            want = reference_peaks(heatmap, threshold, max_peaks)
            for g, w in zip(got, want):
                np.testing.assert_array_equal(g, w)


def test_float32_threshold_keeps_the_float64_rule():
    largest = float(np.finfo(np.float32).max)
    for threshold in (0.05, 0.1, 1 / 3, 0.0, -0.7, 1e-45, 3.5e38, -3.5e38):
        near = np.float32(np.clip(threshold, -largest, largest))
        with np.errstate(over="ignore"):  # the neighbours of the largest float32 are +-inf
            up, down = np.nextafter(near, np.float32(np.inf)), np.nextafter(near, np.float32(-np.inf))
        x = np.array([near, up, down, np.inf, -np.inf, 0.0], dtype=np.float32)
        np.testing.assert_array_equal(x > _float32_threshold(threshold), x.astype(np.float64) > threshold)


def test_decode_batch_equals_decode_per_crop():
    rng = np.random.default_rng(2)
    outputs = rng.normal(0, 0.3, (5, 5, 12, 12)).astype(np.float32)
    outputs[:, 0] = _maps(rng, 5, 12, np.float32)
    outputs[1, 1, 3, 4] = np.inf  # a non-finite canview value drops that peak only
    outputs[3, 0] = 0.0  # a crop without peaks
    batch = decode_batch(outputs, 0.3, max_peaks=6)
    assert len(batch) == 5 and len(batch[3]) == 0
    for output, got in zip(outputs, batch):
        want = decode(output, 0.3, max_peaks=6)
        assert got.grid_shape == want.grid_shape == (12, 12)
        for name in ("rows", "cols", "scores", "canview", "depth", "points"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
        finite = (
            np.isfinite(output[1:4, got.rows, got.cols]).all()
            and np.isfinite(output[4, got.rows, got.cols]).all()
        )
        assert finite


def test_decode_batch_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"\(N, 5, H, W\)"):
        decode_batch(np.zeros((5, 8, 8)))
    with pytest.raises(ValueError, match="threshold"):
        decode_batch(np.zeros((1, 5, 8, 8)), np.nan)
