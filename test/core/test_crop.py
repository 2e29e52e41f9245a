"""Crop transforms: box -> square crop, affine round trips, grid mapping, border handling."""

import numpy as np
import pytest

from starmap_ros.core.boxes import validate_box, whole_image_box
from starmap_ros.core.crop import (
    CropTransform,
    crop_to_grid,
    crop_transform_for_box,
    grid_to_crop,
    warp_crop,
)


def test_square_side_and_centre():
    t = crop_transform_for_box([10, 20, 50, 100], size=64)
    assert t.center == (30.0, 60.0) and t.side == pytest.approx(1.5 * 80)
    t2 = crop_transform_for_box([10, 20, 50, 100], size=64, scale=1.0)
    assert t2.side == pytest.approx(80)


def test_affine_round_trip_and_centre_maps_to_middle():
    t = crop_transform_for_box([10, 20, 50, 100], size=64, rotation=0.3)
    pts = np.random.default_rng(0).uniform(0, 200, size=(20, 2))
    np.testing.assert_allclose(t.crop_to_image(t.image_to_crop(pts)), pts, atol=1e-9)
    np.testing.assert_allclose(t.image_to_crop([[30, 60]]), [[31.5, 31.5]], atol=1e-9)


def test_rotation_is_counter_clockwise_on_screen():
    t = CropTransform(center=(0.0, 0.0), side=10.0, size=11, rotation=np.pi / 2)
    # A point to the right of the centre appears above it in the crop (smaller row).
    np.testing.assert_allclose(t.image_to_crop([[1.0, 0.0]]), [[5.0, 5.0 - 1.1]], atol=1e-9)


def test_grid_mapping_round_trip_and_alignment():
    pts = np.array([[0.0, 0.0], [255.0, 255.0], [100.0, 37.5]])
    np.testing.assert_allclose(grid_to_crop(crop_to_grid(pts, 256, 64), 256, 64), pts)
    np.testing.assert_allclose(crop_to_grid([[1.5, 1.5]], 256, 64), [[0.0, 0.0]])  # centre of a 4x4 cell


def test_warp_crop_samples_the_right_pixels():
    image = np.zeros((100, 100, 3), np.uint8)
    image[40:60, 40:60] = 255
    t = crop_transform_for_box([40, 40, 60, 60], size=30, scale=1.5)
    crop = warp_crop(image, t)
    assert crop.shape == (30, 30, 3)
    assert crop[15, 15].tolist() == [255, 255, 255] and crop[1, 1].tolist() == [0, 0, 0]


def test_crop_past_border_is_padded_and_box_clamped():
    image = np.full((50, 50, 3), 100, np.uint8)
    t = crop_transform_for_box([40, 40, 200, 200], size=32, image_shape=image.shape)
    assert t.center == (pytest.approx(44.75), pytest.approx(44.75))  # clamped to the image
    crop = warp_crop(image, t, border_value=0)
    assert crop[0, 0].tolist() == [100, 100, 100] and crop[-1, -1].tolist() == [0, 0, 0]


def test_grid_to_image_composes():
    t = crop_transform_for_box([0, 0, 64, 64], size=256, scale=1.0)
    np.testing.assert_allclose(t.grid_to_image([[31.5, 31.5]], 64), [[32.0, 32.0]], atol=1e-9)


@pytest.mark.parametrize("box,match", [
    ([1, 2, 3], "4 values"), ([0, 0, np.nan, 5], "NaN"), ([5, 5, 5, 9], "zero or negative"),
    ([5, 5, 1, 9], "zero or negative"),
])
def test_bad_boxes(box, match):
    with pytest.raises(ValueError, match=match):
        validate_box(box)


def test_box_fully_outside_image():
    with pytest.raises(ValueError, match="outside"):
        crop_transform_for_box([200, 200, 300, 300], 64, image_shape=(100, 100, 3))


def test_whole_image_box_and_bad_transform():
    np.testing.assert_allclose(whole_image_box((10, 20, 3)), [-0.5, -0.5, 19.5, 9.5])
    with pytest.raises(ValueError, match="side"):
        CropTransform(center=(0.0, 0.0), side=0.0, size=8)
    with pytest.raises(ValueError, match="scale"):
        crop_transform_for_box([0, 0, 5, 5], 8, scale=-1)
