"""Perspective crops: intrinsics validation, the virtual camera's rotation, the homography and its warp, and the
issue-14 property: a camera turned by R sees the same crop of the same object (up to interpolation)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from starmap_ros.core.crop import crop_transform_for_box, warp_crop
from starmap_ros.core.geometry import rot_x, rotation_error
from starmap_ros.core.intrinsics import (
    CameraMatrixError,
    DistortionCoefficientsError,
    DistortionModelError,
    FocalLengthError,
    ImageSizeError,
    IntrinsicsError,
    NonFiniteIntrinsicsError,
    PinholeIntrinsics,
)
from starmap_ros.core.perspective import (
    PerspectiveCropTransform,
    perspective_crop_for_box,
    real_optical_rotation,
    real_view_rotation,
    virtual_camera_rotation,
    virtual_view_rotation,
)

K = np.array([[300.0, 0.0, 319.5], [0.0, 300.0, 239.5], [0.0, 0.0, 1.0]])
CAMERA = PinholeIntrinsics.from_matrix(K, image_size=(640, 480))
DISTORTED = PinholeIntrinsics.from_matrix(K, [-0.25, 0.08, 0.001, -0.0015, -0.01], "plumb_bob", (640, 480))


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def smooth_texture(shape, seed: int = 0) -> np.ndarray:
    """A low-frequency random RGB image (uint8), so bilinear resampling twice changes it little."""
    noise = np.random.default_rng(seed).uniform(0, 255, size=shape).astype(np.float32)
    blurred = cv2.GaussianBlur(noise, (0, 0), 4.0)
    blurred = (blurred - blurred.min()) / np.ptp(blurred) * 255
    return blurred.astype(np.uint8)


@pytest.mark.parametrize("matrix,kwargs,error,reason", [
    (np.zeros((3, 3)), {}, CameraMatrixError, "bad_camera_matrix"),  # K = 0: last row is not (0, 0, 1)
    ([[0.0, 0, 320], [0, 0, 240], [0, 0, 1]], {}, FocalLengthError, "bad_focal_length"),
    ([[-300.0, 0, 320], [0, 300, 240], [0, 0, 1]], {}, FocalLengthError, "bad_focal_length"),
    ([[np.nan, 0, 320], [0, 300, 240], [0, 0, 1]], {}, NonFiniteIntrinsicsError, "non_finite"),
    ([[300.0, 0, np.inf], [0, 300, 240], [0, 0, 1]], {}, NonFiniteIntrinsicsError, "non_finite"),
    ([[300.0, 2.0, 320], [0, 300, 240], [0, 0, 1]], {}, CameraMatrixError, "bad_camera_matrix"),
    (np.eye(4), {}, CameraMatrixError, "bad_camera_matrix"),
    (K, {"model": "equidistant", "distortion": [0.1, 0, 0, 0]}, DistortionModelError, "unknown_distortion_model"),
    (K, {"model": "plumb_bob", "distortion": [0.1, 0.0, 0.0]}, DistortionCoefficientsError,
     "bad_distortion_coefficients"),
    (K, {"model": "none", "distortion": [0.1, 0, 0, 0, 0]}, DistortionCoefficientsError,
     "bad_distortion_coefficients"),
    (K, {"model": "plumb_bob", "distortion": [0.1, np.nan, 0, 0, 0]}, NonFiniteIntrinsicsError, "non_finite"),
])
def test_bad_intrinsics_raise_named_errors(matrix, kwargs, error, reason):
    with pytest.raises(error) as caught:
        PinholeIntrinsics.from_matrix(matrix, **kwargs)
    assert isinstance(caught.value, IntrinsicsError) and isinstance(caught.value, ValueError)
    assert caught.value.reason == reason


def test_accepted_models_and_zero_coefficients():
    assert not PinholeIntrinsics.from_matrix(K, [0.0] * 5, "plumb_bob").has_distortion
    assert not PinholeIntrinsics.from_matrix(K, [], "").has_distortion
    assert DISTORTED.has_distortion and DISTORTED.distortion[0] == -0.25
    np.testing.assert_array_equal(CAMERA.matrix(), K)
    with pytest.raises(FocalLengthError):
        PinholeIntrinsics.from_horizontal_fov(np.pi, 640, 480)
    wide = PinholeIntrinsics.from_horizontal_fov(np.deg2rad(90.0), 640, 480)
    assert wide.fx == pytest.approx(320.0) and (wide.cx, wide.cy) == (319.5, 239.5)


def test_image_size_mismatch_is_named():
    CAMERA.check_image_shape((480, 640, 3))
    with pytest.raises(ImageSizeError, match="640 x 480") as caught:
        CAMERA.check_image_shape((480, 600, 3))
    assert caught.value.reason == "size_mismatch"
    with pytest.raises(ImageSizeError):
        perspective_crop_for_box([10, 10, 50, 50], 64, CAMERA, image_shape=(400, 640, 3))


@pytest.mark.parametrize("pixel", [(319.5, 239.5), (0.0, 0.0), (639.0, 100.0), (50.0, 470.0), (600.0, 460.0)])
def test_virtual_rotation_is_proper_points_at_the_pixel_and_keeps_x_horizontal(pixel):
    r_v = virtual_camera_rotation(K, pixel)
    np.testing.assert_allclose(r_v @ r_v.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r_v) == pytest.approx(1.0)
    ray = np.array([(pixel[0] - K[0, 2]) / K[0, 0], (pixel[1] - K[1, 2]) / K[1, 1], 1.0])
    np.testing.assert_allclose(r_v @ (ray / np.linalg.norm(ray)), [0.0, 0.0, 1.0], atol=1e-12)
    # the virtual x axis (first row, in real coordinates) has no component along the real y axis
    assert abs(r_v[0, 1]) < 1e-12 and r_v[0, 0] > 0
    if pixel == (319.5, 239.5):
        np.testing.assert_allclose(r_v, np.eye(3), atol=1e-12)


def test_frame_changes_invert_each_other():
    r_v = virtual_camera_rotation(K, (600.0, 80.0))
    rotation = rot_x(0.4) @ rot_y(-0.9)
    back = real_view_rotation(virtual_view_rotation(rotation, r_v), r_v)
    np.testing.assert_allclose(back, rotation, atol=1e-12)
    d = np.diag([1.0, -1.0, -1.0])
    # the optical-frame form agrees with the view-frame form through D
    np.testing.assert_allclose(real_optical_rotation(d @ rotation, r_v), d @ real_view_rotation(rotation, r_v),
                               atol=1e-12)


@pytest.mark.parametrize("camera", [CAMERA, DISTORTED], ids=["pinhole", "plumb_bob"])
def test_homography_round_trip_and_box_centre_at_crop_centre(camera):
    t = perspective_crop_for_box([500, 30, 600, 130], 64, camera, image_shape=(480, 640, 3), rotation=0.2)
    pts = np.random.default_rng(1).uniform([400, 0], [640, 200], size=(30, 2))
    np.testing.assert_allclose(t.crop_to_image(t.image_to_crop(pts)), pts, atol=1e-6)
    np.testing.assert_allclose(t.image_to_crop([t.center]), [[31.5, 31.5]], atol=1e-6)
    h = t.homography()
    np.testing.assert_allclose(h @ t.inverse_homography(), np.eye(3), atol=1e-9)
    grid = np.array([[7.5, 7.5]])  # the middle of a 16-cell grid is the crop centre
    np.testing.assert_allclose(t.grid_to_image(grid, 16), [t.center], atol=1e-6)


def test_undistort_distort_round_trip():
    pts = np.random.default_rng(2).uniform([0, 0], [640, 480], size=(50, 2))
    np.testing.assert_allclose(DISTORTED.distort_pixels(DISTORTED.undistort_pixels(pts)), pts, atol=1e-6)
    assert np.abs(DISTORTED.undistort_pixels(pts) - pts).max() > 5  # the model does move corner pixels
    # past the radius where the radial polynomial folds back, a ray has no place in the image
    fold = DISTORTED.max_undistorted_radius
    assert 1.9 < fold < 2.1 and CAMERA.max_undistorted_radius == np.inf
    beyond = DISTORTED.distort_pixels([[319.5 + 300 * (fold + 0.05), 239.5], [319.5 + 300 * (fold - 0.05), 239.5]])
    assert np.isnan(beyond[0]).all() and np.isfinite(beyond[1]).all()


def test_centred_box_gives_the_affine_crop():
    box = [279.5, 209.5, 359.5, 269.5]  # centred on the principal point: R_v = I
    image = smooth_texture((480, 640, 3))
    t = perspective_crop_for_box(box, 64, CAMERA, image_shape=image.shape)
    affine = crop_transform_for_box(box, 64, image_shape=image.shape)
    np.testing.assert_allclose(t.virtual_rotation, np.eye(3), atol=1e-12)
    assert t.side == pytest.approx(affine.side)
    np.testing.assert_allclose(t.homography()[:2], affine.matrix(), atol=1e-9)
    diff = np.abs(warp_crop(image, t).astype(int) - warp_crop(image, affine).astype(int))
    assert diff.max() <= 1


def test_side_is_measured_in_the_virtual_camera():
    box = [560.0, 20.0, 620.0, 80.0]  # near a corner: the box looks smaller from the virtual camera
    t = perspective_crop_for_box(box, 64, CAMERA)
    r_v = t.virtual_rotation
    corners = np.array([[560, 20, 1], [620, 20, 1], [620, 80, 1], [560, 80, 1]], dtype=np.float64)
    virtual = (K @ r_v @ np.linalg.inv(K) @ corners.T).T
    virtual = virtual[:, :2] / virtual[:, 2:]
    assert t.side == pytest.approx(1.5 * np.ptp(virtual, axis=0).max())
    assert t.side < 1.5 * 60


@pytest.mark.parametrize("camera", [CAMERA, DISTORTED], ids=["pinhole", "plumb_bob"])
def test_warp_puts_an_image_dot_where_image_to_crop_says(camera):
    image = np.zeros((480, 640, 3), np.uint8)
    dot = (583.3, 61.7)
    cv2.circle(image, (int(round(dot[0] * 16)), int(round(dot[1] * 16))), 3 * 16, (255, 255, 255), -1,
               cv2.LINE_AA, shift=4)
    t = perspective_crop_for_box([540, 20, 620, 100], 128, camera, image_shape=image.shape)
    crop = t.warp(image)
    assert crop.shape == (128, 128, 3) and crop.dtype == np.uint8
    weights = crop[:, :, 0].astype(np.float64)
    rows, cols = np.mgrid[0:128, 0:128]
    centroid = np.array([(weights * cols).sum(), (weights * rows).sum()]) / weights.sum()
    np.testing.assert_allclose(centroid, t.image_to_crop([dot])[0], atol=0.1)
    out = np.full((128, 128, 3), 7, np.uint8)
    assert warp_crop(image, t, out=out) is not None and np.array_equal(out, crop)  # one warp into the batch


def test_distortion_map_matches_crop_to_image():
    from starmap_ros.core.perspective import _dense_source_map, _source_map

    for box, rotation in (([400, 100, 480, 180], 0.0), ([100, 300, 180, 420], 0.4), ([250, 200, 330, 260], -0.2)):
        t = perspective_crop_for_box(box, 48, DISTORTED, rotation=rotation)
        fast, dense = _source_map(t), _dense_source_map(t)
        np.testing.assert_allclose(fast, dense, atol=2e-3)
        np.testing.assert_allclose(fast[5, 40], t.crop_to_image([[40.0, 5.0]])[0], atol=2e-3)
    # a crop reaching past the model's fold: those pixels map nowhere (no folded copy of the image)
    t = PerspectiveCropTransform(DISTORTED, (630.0, 10.0), 400.0, 48)
    source = _source_map(t)
    assert np.isnan(t.crop_to_image([[47.0, 0.0]])).all() and (source[0, 47] < -1e5).all()


def test_outside_the_image_is_the_border_value():
    image = np.full((480, 640, 3), 200, np.uint8)
    t = perspective_crop_for_box([600, 440, 639, 479], 32, CAMERA)
    crop = t.warp(image, border_value=0)
    assert crop[0, 0].tolist() == [200, 200, 200] and crop[-1, -1].tolist() == [0, 0, 0]
    gray = t.warp(image[:, :, 0])
    assert gray.shape == (32, 32)


def test_bad_perspective_crop_arguments():
    with pytest.raises(ValueError, match="side"):
        PerspectiveCropTransform(CAMERA, (10.0, 10.0), 0.0, 64)
    with pytest.raises(ValueError, match="center"):
        PerspectiveCropTransform(CAMERA, (np.nan, 10.0), 10.0, 64)
    with pytest.raises(ValueError, match="scale"):
        perspective_crop_for_box([10, 10, 50, 50], 64, CAMERA, scale=0.0)


@pytest.mark.parametrize("pan_deg,tilt_deg,start", [(30.0, 15.0, (319.5, 239.5)), (-35.0, 0.0, (420.0, 300.0)),
                                                     (0.0, -25.0, (319.5, 239.5))])
def test_turned_camera_sees_the_same_crop(pan_deg, tilt_deg, start):
    """Camera 2 = camera 1 turned by pan/tilt M (p_2 = M p_1): its image is the warp K M K^-1 of image 1, and
    the perspective crop on the ray of the same point is the same crop, up to interpolation; the affine crop
    is not (the object's perspective changes across the image)."""
    image1 = smooth_texture((480, 640, 3), seed=3)
    m = rot_y(np.deg2rad(pan_deg)) @ rot_x(np.deg2rad(tilt_deg))
    to_image2 = K @ m @ np.linalg.inv(K)
    image2 = cv2.warpPerspective(image1, to_image2, (640, 480), flags=cv2.INTER_LINEAR)
    start2 = to_image2 @ np.array([*start, 1.0])
    start2 = tuple(start2[:2] / start2[2])
    crop1 = PerspectiveCropTransform(CAMERA, start, 90.0, 64)
    crop2 = PerspectiveCropTransform(CAMERA, start2, 90.0, 64)
    # the two virtual cameras are one camera: R_v2 M = R_v1
    np.testing.assert_allclose(crop2.virtual_rotation @ m, crop1.virtual_rotation, atol=1e-9)
    a, b = crop1.warp(image1).astype(np.float64), crop2.warp(image2).astype(np.float64)
    assert np.abs(a - b).mean() < 1.5 and np.abs(a - b).max() < 12
    shifted = PerspectiveCropTransform(CAMERA, (start2[0] + 4.0, start2[1]), 90.0, 64).warp(image2)
    assert np.abs(a - shifted).mean() > 3 * np.abs(a - b).mean()  # the comparison can tell crops apart
    affine1 = crop_transform_for_box(_box_around(start, 60.0), 64, scale=1.5)
    affine2 = crop_transform_for_box(_box_around(start2, 60.0), 64, scale=1.5)
    affine_diff = np.abs(warp_crop(image1, affine1).astype(float) - warp_crop(image2, affine2).astype(float))
    assert affine_diff.mean() > 3 * np.abs(a - b).mean()
    # the frame change maps camera 1's orientations to camera 2's: R_opt2 = M R_opt1
    rotation1 = rot_x(0.3) @ rot_y(1.1)
    virtual = crop1.virtual_rotation @ rotation1  # what both virtual cameras see
    assert rotation_error(crop2.to_real_optical(virtual), m @ rotation1) < 1e-9


def _box_around(center, side: float) -> list[float]:
    return [center[0] - side / 2, center[1] - side / 2, center[0] + side / 2, center[1] + side / 2]
