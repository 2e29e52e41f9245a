"""~/keypoints x, y, z: each keypoint on its pixel ray at the object's depth, in the optical frame."""

from __future__ import annotations

import numpy as np
from std_msgs.msg import Header

from starmap_ros.ros.pointcloud import KEYPOINT_DTYPE, pointcloud2_to_structured
from starmap_ros.ros.result_messages import PinholeCamera, keypoint_table, keypoints_message, marker_array_message
from test.ros.result_fixtures import make_frame, make_object

CAMERA = PinholeCamera(fx=200.0, fy=250.0, cx=69.5, cy=49.5)


def test_principal_point_is_on_the_axis_at_unit_depth_and_another_pixel_on_its_ray():
    obj = make_object(0, [40, 20, 100, 80], [(69.5, 49.5), (169.5, -0.5)], [0.9, 0.5])
    table = keypoint_table(make_frame([obj]), CAMERA)
    assert table.dtype == KEYPOINT_DTYPE
    xyz = np.stack([table["x"], table["y"], table["z"]], axis=1)
    # (169.5 - 69.5) / 200 = 0.5, (-0.5 - 49.5) / 250 = -0.2
    np.testing.assert_allclose(xyz, [[0.0, 0.0, 1.0], [0.5, -0.2, 1.0]], atol=1e-7)
    np.testing.assert_allclose(table["u"], [69.5, 169.5])
    np.testing.assert_allclose(table["score"], [0.9, 0.5])


def test_metric_depth_scales_the_rays():
    # calibrated camera, chair 0.5 m, scale 0.8, crop side 100 px: depth = 200 * 0.5 / (0.8 * 100) = 1.25 m
    calibrated = PinholeCamera(200.0, 250.0, 69.5, 49.5, calibrated=True)
    obj = make_object(0, [40, 20, 100, 80], [(69.5, 49.5), (169.5, -0.5)], [0.9, 0.5], scale=0.8, side=100.0)
    table = keypoint_table(make_frame([obj]), calibrated, sizes={"chair": 0.5})
    xyz = np.stack([table["x"], table["y"], table["z"]], axis=1)
    np.testing.assert_allclose(xyz, [[0.0, 0.0, 1.25], [0.625, -0.25, 1.25]], atol=1e-6)
    unsized = keypoint_table(make_frame([obj]), calibrated, sizes={"car": 0.5})  # another category: unit depth
    np.testing.assert_allclose(unsized["z"], [1.0, 1.0])


def test_without_a_camera_the_assumed_one_of_the_image_is_used():
    # 100 x 140 image: f = 140, principal point (69.5, 49.5): (139.5 - 69.5) / 140 = 0.5
    objects = [make_object(0, [0, 0, 10, 10], [(139.5, 49.5)], [1.0]),
               make_object(1, [0, 0, 10, 10], [], [], estimate=False, status="too_few_keypoints"),
               make_object(2, [0, 0, 10, 10], [(69.5, 119.5)], [1.0])]
    table = keypoint_table(make_frame(objects))
    assert table["object_index"].tolist() == [0, 2]
    np.testing.assert_allclose(np.stack([table["x"], table["y"], table["z"]], axis=1),
                               [[0.5, 0.0, 1.0], [0.0, 0.5, 1.0]], atol=1e-7)


def test_cloud_carries_the_points_and_markers_show_the_same_ones():
    obj = make_object(0, [40, 20, 100, 80], [(69.5, 49.5), (169.5, -0.5)], [0.9, 0.5])
    frame = make_frame([obj])
    cloud = pointcloud2_to_structured(keypoints_message(frame, Header(frame_id="cam"), CAMERA))
    assert list(cloud.dtype.names[-3:]) == ["x", "y", "z"]
    np.testing.assert_allclose(cloud["x"], [0.0, 0.5], atol=1e-7)
    dots = [m for m in marker_array_message(frame, Header(), CAMERA).markers if m.ns == "starmap_keypoints"][0]
    np.testing.assert_allclose([[p.x, p.y, p.z] for p in dots.points], [[0.0, 0.0, 1.0], [0.5, -0.2, 1.0]],
                               atol=1e-7)
