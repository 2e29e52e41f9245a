"""find_peaks and decode on hand-made maps."""

import numpy as np
import pytest

from starmap_ros.core.decode import decode, find_peaks, lift_to_view


def test_single_peak_and_threshold():
    h = np.zeros((8, 8))
    h[3, 4] = 0.5
    rows, cols, scores = find_peaks(h, 0.05)
    assert rows.tolist() == [3] and cols.tolist() == [4] and scores.tolist() == [0.5]
    assert len(find_peaks(h, 0.5)[0]) == 0  # strictly greater than the threshold


def test_border_and_corner_peaks():
    h = np.zeros((5, 6))
    h[0, 0] = 0.9
    h[4, 5] = 0.8
    h[0, 3] = 0.7
    rows, cols, _ = find_peaks(h, 0.1)
    assert list(zip(rows.tolist(), cols.tolist())) == [(0, 0), (4, 5), (0, 3)]


def test_plateau_keeps_first_in_raster_order():
    h = np.zeros((6, 6))
    h[2, 2:5] = 0.6  # horizontal run
    h[4:6, 0] = 0.3  # vertical run at the border
    rows, cols, _ = find_peaks(h, 0.1)
    assert list(zip(rows.tolist(), cols.tolist())) == [(2, 2), (4, 0)]


def test_square_plateau_single_peak():
    h = np.zeros((6, 6))
    h[1:3, 1:3] = 0.4
    rows, cols, _ = find_peaks(h, 0.1)
    assert list(zip(rows.tolist(), cols.tolist())) == [(1, 1)]


def test_neighbour_suppression_and_sorting():
    h = np.zeros((7, 7))
    h[3, 3] = 0.5
    h[3, 4] = 0.4  # a neighbour, not a peak
    h[6, 6] = 0.9
    h[0, 6] = 0.2
    rows, cols, scores = find_peaks(h, 0.1)
    assert list(zip(rows.tolist(), cols.tolist())) == [(6, 6), (3, 3), (0, 6)]
    assert np.all(np.diff(scores) <= 0)
    assert len(find_peaks(h, 0.1, max_peaks=2)[0]) == 2


def test_nan_does_not_peak_or_block():
    h = np.zeros((4, 4))
    h[1, 1] = np.nan
    h[1, 2] = 0.5
    rows, cols, _ = find_peaks(h, 0.1)
    assert list(zip(rows.tolist(), cols.tolist())) == [(1, 2)]


def test_bad_shapes():
    with pytest.raises(ValueError, match="2-D"):
        find_peaks(np.zeros((2, 3, 4)), 0.1)
    with pytest.raises(ValueError, match=r"\(5, H, W\)"):
        decode(np.zeros((4, 8, 8)), 0.1)


def test_decode_reads_channels_at_peaks_and_lifts():
    out = np.zeros((5, 16, 16), dtype=np.float32)
    out[0, 4, 10] = 0.8
    out[1:4, 4, 10] = [0.1, -0.2, 0.3]
    out[4, 4, 10] = 0.05
    kp = decode(out, 0.05)
    assert len(kp) == 1
    np.testing.assert_allclose(kp.canview[0], [0.1, -0.2, 0.3], atol=1e-6)
    np.testing.assert_allclose(kp.points[0], [10 / 16, (16 - 4) / 16, 0.05], atol=1e-6)
    np.testing.assert_allclose(kp.grid_xy[0], [10, 4])
    assert kp.grid_shape == (16, 16)


def test_decode_drops_non_finite_channel_values():
    out = np.zeros((5, 8, 8), dtype=np.float32)
    out[0, 2, 2] = 0.9
    out[0, 5, 5] = 0.8
    out[1, 2, 2] = np.inf
    kp = decode(out, 0.1)
    assert len(kp) == 1 and kp.rows.tolist() == [5]


def test_lift_rectangular_grid():
    p = lift_to_view([0, 8], [0, 4], [0.0, 1.0], (8, 4))
    np.testing.assert_allclose(p, [[0, 1, 0], [1, 0, 1]])


def test_infinite_values_are_not_peaks():
    h = np.zeros((5, 5))
    h[1, 1] = np.inf
    h[3, 3] = 0.6
    h[0, 4] = -np.inf
    rows, cols, _ = find_peaks(h, 0.1)
    assert list(zip(rows.tolist(), cols.tolist())) == [(3, 3)]
