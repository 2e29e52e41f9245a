"""The published position of an object cut with a perspective crop: on the box-centre ray, at the distance the
crop's virtual-camera side gives, for an object placed at a known 3D point off the axis of a wide camera."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from starmap_ros.core.crop import crop_transform_for_box
from starmap_ros.core.intrinsics import PinholeIntrinsics
from starmap_ros.core.perspective import perspective_crop_for_box
from starmap_ros.ros.result_messages import PinholeCamera, object_position
from test.ros.result_fixtures import make_object

K = np.array([[300.0, 0.0, 320.0], [0.0, 300.0, 240.0], [0.0, 0.0, 1.0]])  # 640 x 480, about 94 deg wide
CAMERA = PinholeCamera(300.0, 300.0, 320.0, 240.0, calibrated=True)
OBJECT_M = 0.4  # the category's size in metres
POINT = np.array([1.5, -0.6, 2.0])  # the object's centre in the optical frame, metres: about 38 deg off axis
PLUMB_BOB = (-0.12, 0.03, 0.001, -0.0005, 0.0)


def _project(point, distortion=()) -> np.ndarray:
    coefficients = np.asarray(distortion if distortion else np.zeros(5), dtype=np.float64)
    pixels, _ = cv2.projectPoints(point.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, coefficients)
    return pixels.reshape(2)


def _seen(intrinsics: PinholeIntrinsics, distortion=()):
    """The object as the pipeline would report it: a box around its projected centre, the perspective crop of
    that box, and the scale the solver finds for an object of OBJECT_M at |POINT| (canonical units -> crop
    side: the object spans fx * size / distance virtual pixels)."""
    u, v = _project(POINT, distortion)
    box = [u - 40.0, v - 30.0, u + 40.0, v + 30.0]
    transform = perspective_crop_for_box(box, 64, intrinsics, 1.5, (480, 640, 3))
    scale = 300.0 * OBJECT_M / (np.linalg.norm(POINT) * transform.side)
    obj = make_object(0, box, scale=float(scale), side=transform.side)
    return dataclasses.replace(obj, transform=transform)


def test_metric_position_is_the_point_on_the_box_centre_ray():
    obj = _seen(PinholeIntrinsics.from_matrix(K, image_size=(640, 480)))
    position = object_position(obj, CAMERA, OBJECT_M)
    np.testing.assert_allclose(position, POINT, atol=1e-9)
    # The affine reading of the same numbers (distance taken as the optical z) would put it 29 % too far.
    assert np.linalg.norm(POINT) / POINT[2] == pytest.approx(1.2855, abs=1e-3)
    unit = object_position(obj, CAMERA)  # no size: the same ray at z = 1
    np.testing.assert_allclose(unit, POINT / POINT[2], atol=1e-9)


def test_the_ray_goes_through_the_undistorted_box_centre():
    intrinsics = PinholeIntrinsics.from_matrix(K, PLUMB_BOB, "plumb_bob", (640, 480))
    obj = _seen(intrinsics, PLUMB_BOB)
    np.testing.assert_allclose(object_position(obj, CAMERA, OBJECT_M), POINT, atol=1e-6)
    # the raw pixel's pinhole ray misses the point: the distortion moved the box centre
    u, v = (obj.box[:2] + obj.box[2:]) / 2.0
    raw_ray = CAMERA.ray(u, v)
    angle = np.arccos(raw_ray @ POINT / np.linalg.norm(raw_ray) / np.linalg.norm(POINT))
    assert np.rad2deg(angle) > 1.0


def test_affine_crops_keep_the_optical_z():
    box = np.array([400.0, 100.0, 480.0, 160.0])
    transform = crop_transform_for_box(box, 64, 1.5, (480, 640, 3))
    obj = dataclasses.replace(make_object(0, box, scale=0.5, side=transform.side), transform=transform)
    position = object_position(obj, CAMERA, OBJECT_M)
    z = 300.0 * OBJECT_M / (0.5 * 120.0)  # side = 1.5 x 80 px
    np.testing.assert_allclose(position, z * np.array([(440.0 - 320.0) / 300.0, (130.0 - 240.0) / 300.0, 1.0]))
