"""~/detections: vision_msgs/Detection3DArray from pipeline results, as rclpy and rosbags messages."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Header

from starmap_ros.bag import messages as bag_messages
from starmap_ros.core.boxes import Boxes
from starmap_ros.ros.detection3d_messages import detection3d_array_message, pose_covariance
from starmap_ros.ros.result_messages import PinholeCamera
from starmap_ros.ros.vision_msgs_types import DETECTION3D_ARRAY
from test.ros.result_fixtures import QUARTER_TURN_Z, make_frame, make_object
from test.ros.vision_msgs_defs import cdr_round_trip, make_header, rclpy_vision_msgs, typestore

CAMERA = PinholeCamera.assumed((100, 140))  # f = 140, principal point (69.5, 49.5)
IDS = ("det-a", "", "det-c")


def frame_and_boxes():
    """An estimate (box centred on the principal point, peak scores with mean 0.5), one without (too few
    keypoints, box centre 70 px right of the principal point) and a rejected NaN box."""
    objects = [
        make_object(0, [59.5, 39.5, 79.5, 59.5], [(60, 40), (70, 50), (75, 55)], [0.2, 0.4, 0.9]),
        make_object(1, [129.5, 39.5, 149.5, 59.5], [(130, 50)], [0.3], estimate=False,
                    status="too_few_keypoints", class_id="7"),
        make_object(2, [math.nan, 0, 10, 10], estimate=False, status="rejected_box:non_finite", class_id="car"),
    ]
    boxes = Boxes([o.box for o in objects], [0.9, 0.8, 0.7], [o.class_id for o in objects], IDS)
    return make_frame(objects), boxes


def build(frame, boxes, header=None, **options):
    """The rosbags message (always available; the rclpy one needs the built vision_msgs)."""
    header = header if header is not None else make_header()
    return detection3d_array_message(frame, boxes, header, CAMERA, types=typestore().types, **options)


def rclpy_detection3d_array():
    return rclpy_vision_msgs().Detection3DArray


def covariance_of(detection) -> np.ndarray:
    return np.asarray(detection.results[0].pose.covariance, dtype=np.float64).reshape(6, 6)


def quaternion_of(pose) -> list[float]:
    return [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]


def check_detections(msg, frame_id="camera_optical_frame"):
    """The fields every builder (rclpy, rosbags, after CDR) must give for ``frame_and_boxes``."""
    detections = msg.detections
    assert [d.id for d in detections] == list(IDS)
    assert [d.results[0].hypothesis.class_id for d in detections] == ["chair", "7", "car"]
    assert [d.header.frame_id for d in detections] == [frame_id] * 3 and msg.header.frame_id == frame_id
    np.testing.assert_allclose([d.results[0].hypothesis.score for d in detections], [0.5, 0.0, 0.0])
    estimate, without, rejected = detections
    np.testing.assert_allclose(quaternion_of(estimate.results[0].pose.pose), QUARTER_TURN_Z)
    position = estimate.results[0].pose.pose.position
    np.testing.assert_allclose([position.x, position.y, position.z], [0.0, 0.0, 1.0])
    centre = without.bbox.center.position  # (139.5 - 69.5) / 140 = 0.5 at unit depth
    np.testing.assert_allclose([centre.x, centre.y, centre.z], [0.5, 0.0, 1.0])
    for detection in (without, rejected):
        assert quaternion_of(detection.results[0].pose.pose) == [0.0, 0.0, 0.0, 1.0]
        assert quaternion_of(detection.bbox.center) == [0.0, 0.0, 0.0, 1.0]
        np.testing.assert_array_equal(covariance_of(detection), np.diag([-1.0] * 6))
    rejected_position = rejected.results[0].pose.pose.position
    assert [rejected_position.x, rejected_position.y, rejected_position.z] == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(quaternion_of(estimate.bbox.center), QUARTER_TURN_Z)


def test_rclpy_message_keeps_ids_order_class_ids_and_marks_missing_estimates():
    detection3d_array = rclpy_detection3d_array()
    frame, boxes = frame_and_boxes()
    msg = detection3d_array_message(frame, boxes, Header(frame_id="camera_optical_frame"), CAMERA)
    assert isinstance(msg, detection3d_array)
    check_detections(msg)
    check_detections(deserialize_message(serialize_message(msg), detection3d_array))
    # the same bytes read by a rosbags typestore with vision_msgs registered
    check_detections(typestore().deserialize_cdr(serialize_message(msg), DETECTION3D_ARRAY))


def test_rosbags_message_survives_a_cdr_round_trip():
    frame, boxes = frame_and_boxes()
    msg = build(frame, boxes, make_header(5))
    assert type(msg).__msgtype__ == DETECTION3D_ARRAY  # a rosbags class
    check_detections(cdr_round_trip(msg, DETECTION3D_ARRAY))
    written = bag_messages.detection3d_array(typestore(), frame, boxes, make_header(5), CAMERA)
    check_detections(cdr_round_trip(written, DETECTION3D_ARRAY))


def test_confidence_replaces_the_mean_peak_score_only_where_there_is_an_estimate():
    frame, boxes = frame_and_boxes()
    scored = build(frame, boxes, confidence=[0.8, 0.9, 0.7])
    assert [d.results[0].hypothesis.score for d in scored.detections] == [0.8, 0.0, 0.0]
    unknown = build(frame, boxes, confidence=[math.nan, None, None])
    assert unknown.detections[0].results[0].hypothesis.score == pytest.approx(0.5)


def test_covariance_layout_position_unknown_rotation_from_the_caller():
    frame, boxes = frame_and_boxes()
    rotation = np.array([[0.01, 0.002, 0.0], [0.002, 0.02, 0.0], [0.0, 0.0, 0.03]])
    msg = build(frame, boxes, covariance=[rotation, rotation, None])
    cov = covariance_of(msg.detections[0])
    np.testing.assert_array_equal(cov[:3, :3], np.diag([-1.0, -1.0, -1.0]))
    np.testing.assert_array_equal(cov[3:, 3:], rotation)
    np.testing.assert_array_equal(cov[:3, 3:], np.zeros((3, 3)))
    np.testing.assert_array_equal(cov[3:, :3], np.zeros((3, 3)))
    assert cov[3, 4] == 0.002 and cov.reshape(-1)[3 * 6 + 4] == 0.002  # row-major: row 3, column 4
    # no estimate: the caller's matrix is ignored, the rotation stays unknown
    np.testing.assert_array_equal(covariance_of(msg.detections[1]), np.diag([-1.0] * 6))
    # a non-finite rotation covariance is unknown too
    np.testing.assert_array_equal(pose_covariance(np.full((3, 3), math.nan)).reshape(6, 6), np.diag([-1.0] * 6))
    plain = build(frame, boxes)
    np.testing.assert_array_equal(covariance_of(plain.detections[0]), np.diag([-1.0] * 6))


def test_bbox_size_is_the_category_cube_in_metres_when_known():
    frame, boxes = frame_and_boxes()
    msg = build(frame, boxes, sizes={"chair": 0.5, "7": 2.0})
    sizes = [(d.bbox.size.x, d.bbox.size.y, d.bbox.size.z) for d in msg.detections]
    assert sizes == [(0.5, 0.5, 0.5), (2.0, 2.0, 2.0), (0.0, 0.0, 0.0)]


def test_whole_image_and_empty_frames():
    frame, _ = frame_and_boxes()
    without_boxes = build(frame, None)
    assert [d.id for d in without_boxes.detections] == ["", "", ""]
    empty = build(make_frame([]), Boxes.empty(), make_header(frame_id="cam"))
    assert empty.detections == [] and empty.header.frame_id == "cam"


def test_bad_arguments_are_named():
    frame, boxes = frame_and_boxes()
    with pytest.raises(ValueError, match="boxes has 2 detections but the frame 3"):
        build(frame, boxes.subset([0, 1]))
    with pytest.raises(ValueError, match=r"confidence needs one entry per input detection \(3\)"):
        build(frame, boxes, confidence=[0.5])
    with pytest.raises(ValueError, match="3 x 3"):
        build(frame, boxes, covariance=[np.eye(6)] * 3)
    with pytest.raises(ValueError, match="types="):
        detection3d_array_message(frame, boxes, make_header(), CAMERA)
    with pytest.raises(ValueError, match="register vision_msgs"):
        detection3d_array_message(frame, boxes, make_header(), CAMERA, types=get_typestore(Stores.ROS2_JAZZY).types)
