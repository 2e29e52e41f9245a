"""core.decode's read="neighbourhood": the score-weighted 3 x 3 average of channels 1-4 around each peak."""

from __future__ import annotations

import numpy as np
import pytest

from starmap_ros.core.decode import decode, decode_batch


def _output(peaks, size=9):
    out = np.zeros((5, size, size), np.float32)
    for r, c in peaks:
        out[0, r, c] = 1.0
    return out


def test_default_read_is_the_peak_cell():
    out = _output([(4, 4)])
    out[1:5] = np.random.default_rng(0).normal(size=(4, 9, 9))
    k = decode(out, 0.5)
    assert np.allclose(k.canview[0], out[1:4, 4, 4]) and np.isclose(k.depth[0], out[4, 4, 4])


def test_neighbourhood_weights_by_score_and_ignores_outside_cells():
    out = _output([(4, 4), (0, 0)])
    out[0, 4, 5] = 0.5  # one neighbour at half the peak's score
    out[0, 3, 4] = -2.0  # negative scores count 0
    out[1, 4, 5], out[1, 3, 4], out[4, 4, 4] = 3.0, 100.0, 6.0
    out[1, 0, 0], out[1, 0, 1], out[0, 0, 1] = 2.0, 4.0, 0.5
    k = decode(out, 0.9, read="neighbourhood")
    by_cell = {(int(r), int(c)): i for i, (r, c) in enumerate(zip(k.rows, k.cols))}
    centre, corner = by_cell[(4, 4)], by_cell[(0, 0)]
    assert np.isclose(k.canview[centre, 0], (1.0 * 0.0 + 0.5 * 3.0) / 1.5)
    assert np.isclose(k.depth[centre], 6.0 / 1.5)
    assert np.isclose(k.canview[corner, 0], (2.0 + 0.5 * 4.0) / 1.5)  # cells off the grid are left out


def test_linear_field_reads_back_its_centre_and_batch_matches_single():
    rows, cols = np.mgrid[0:9, 0:9]
    out = _output([(4, 4)])
    out[0] = np.exp(-((rows - 4) ** 2 + (cols - 4) ** 2) / 2.0)  # symmetric weights around the peak
    out[1], out[2], out[3], out[4] = 0.1 * cols, -0.2 * rows, 0.05 * (rows + cols), 0.3 * cols
    k = decode(out, 0.5, read="neighbourhood")
    assert np.allclose(k.canview[0], out[1:4, 4, 4], atol=1e-6) and np.isclose(k.depth[0], out[4, 4, 4], atol=1e-6)
    batch = decode_batch(np.stack([out, out]), 0.5, read="neighbourhood")
    assert np.allclose(batch[1].canview, k.canview)


def test_non_finite_neighbour_drops_the_peak_and_bad_mode_is_named():
    out = _output([(4, 4)])
    out[2, 4, 5], out[0, 4, 5] = np.nan, 0.5
    assert len(decode(out, 0.9, read="neighbourhood")) == 0 and len(decode(out, 0.9)) == 1
    with pytest.raises(ValueError, match="read"):
        decode(out, 0.5, read="mean")
