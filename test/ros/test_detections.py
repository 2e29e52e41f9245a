"""Boxes from Detection2DArray (vision_msgs via rosbags) and box-table PointCloud2, and box validation."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from std_msgs.msg import Header as RclpyHeader

from starmap_ros.core.boxes import DROP_REASONS, Boxes, box_drop_reasons, validate_box, validate_boxes
from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.pointcloud import BOX_TABLE_DTYPE, PointCloudError, structured_to_pointcloud2
from starmap_ros.ros.vision_msgs_types import DETECTION2D_ARRAY
from test.ros.vision_msgs_defs import cdr_round_trip, make_detection2d_array, make_header, typestore


def detections_msg(*args, **kwargs):
    return cdr_round_trip(make_detection2d_array(*args, **kwargs), DETECTION2D_ARRAY)


def test_detection2d_array_gives_corners_scores_and_classes_in_order():
    boxes_xyxy = [[10.0, 20.0, 50.0, 80.0], [0.5, 1.25, 3.5, 2.75], [100.0, 0.0, 140.0, 30.0]]
    msg = detections_msg(boxes_xyxy, scores=[0.9, 0.3, 0.6], class_ids=["chair", "car", "7"],
                         header=make_header(42))
    boxes = boxes_from_detection2d_array(msg)
    np.testing.assert_allclose(boxes.xyxy, boxes_xyxy)
    np.testing.assert_allclose(boxes.scores, [0.9, 0.3, 0.6])
    assert boxes.class_ids == ("chair", "car", "7") and len(boxes) == 3


def test_best_hypothesis_wins_and_missing_results_default():
    msg = detections_msg([[0, 0, 10, 10]] * 4, results=[
        [("car", 0.2), ("bus", 0.7), ("bike", 0.5)],
        [],
        [("a", math.nan), ("b", 0.1)],
        [("only_nan", math.nan)],
    ])
    boxes = boxes_from_detection2d_array(msg)
    assert boxes.class_ids == ("bus", "", "b", "only_nan")
    np.testing.assert_allclose(boxes.scores[:3], [0.7, 1.0, 0.1])
    assert math.isnan(boxes.scores[3])


def test_rotated_box_becomes_its_enclosing_box():
    msg = detections_msg([[0, 0, 40, 20], [0, 0, 40, 20]], thetas=[math.pi / 2, math.pi / 4])
    boxes = boxes_from_detection2d_array(msg)
    np.testing.assert_allclose(boxes.xyxy[0], [10, -10, 30, 30], atol=1e-9)
    half = (20 + 10) / math.sqrt(2)
    np.testing.assert_allclose(boxes.xyxy[1], [20 - half, 10 - half, 20 + half, 10 + half], atol=1e-9)


def test_empty_detection_array():
    boxes = boxes_from_detection2d_array(detections_msg(np.zeros((0, 4))))
    assert len(boxes) == 0 and boxes.xyxy.shape == (0, 4) and boxes.class_ids == ()


def test_wrong_message_or_layout_is_reported():
    with pytest.raises(ValueError, match="detections_type"):
        boxes_from_detection2d_array(SimpleNamespace(header=None))
    # vision_msgs 3.x (Foxy) had bbox.center as geometry_msgs/Pose2D with x, y directly
    old = SimpleNamespace(detections=[SimpleNamespace(
        bbox=SimpleNamespace(center=SimpleNamespace(x=1.0, y=2.0, theta=0.0), size_x=2.0, size_y=2.0),
        results=[])])
    with pytest.raises(ValueError, match="Humble/Jazzy"):
        boxes_from_detection2d_array(old)


def box_table(rows, dtype=BOX_TABLE_DTYPE):
    rec = np.zeros(len(rows), dtype=dtype)
    for i, row in enumerate(rows):
        for name, value in zip(dtype.names, row):
            rec[i][name] = value
    return rec


def test_box_table_rclpy_and_rosbags():
    rec = box_table([(1, 2, 11, 22, 0.5, 3), (5, 5, 9, 9, 0.75, -1)])
    types = typestore().types
    rosbags_msg = cdr_round_trip(
        structured_to_pointcloud2(rec, make_header(), types["sensor_msgs/msg/PointCloud2"],
                                  types["sensor_msgs/msg/PointField"]), "sensor_msgs/msg/PointCloud2")
    for msg in (structured_to_pointcloud2(rec, RclpyHeader()), rosbags_msg):
        boxes = boxes_from_box_table(msg)
        np.testing.assert_allclose(boxes.xyxy, [[1, 2, 11, 22], [5, 5, 9, 9]])
        np.testing.assert_allclose(boxes.scores, [0.5, 0.75])
        assert boxes.class_ids == ("3", "-1") and boxes.xyxy.dtype == np.float64


def test_box_table_any_field_order_and_optional_columns():
    dtype = np.dtype([("y_max", "<f8"), ("x_min", "<f8"), ("x_max", "<f4"), ("y_min", "<i4")])
    boxes = boxes_from_box_table(structured_to_pointcloud2(box_table([(9, 1, 4, 2)], dtype), RclpyHeader()))
    np.testing.assert_allclose(boxes.xyxy, [[1, 2, 4, 9]])
    np.testing.assert_allclose(boxes.scores, [1.0])
    assert boxes.class_ids == ("",)


def test_box_table_empty_and_missing_fields():
    assert len(boxes_from_box_table(structured_to_pointcloud2(box_table([]), RclpyHeader()))) == 0
    dtype = np.dtype([("x_min", "<f4"), ("y_min", "<f4"), ("score", "<f4")])
    with pytest.raises(PointCloudError, match=r"lacks the field\(s\) \['x_max', 'y_max'\]"):
        boxes_from_box_table(structured_to_pointcloud2(box_table([(0, 0, 1)], dtype), RclpyHeader()))


def test_boxes_are_frozen_and_checked():
    boxes = Boxes([[0, 0, 1, 1]], [0.5], ["a"])
    with pytest.raises(ValueError):
        boxes.xyxy[0, 0] = 3
    with pytest.raises(ValueError, match="as many scores"):
        Boxes([[0, 0, 1, 1]], [0.5, 0.2], ["a"])
    whole = Boxes.whole_image((480, 640, 3))
    np.testing.assert_allclose(whole.xyxy, [[-0.5, -0.5, 639.5, 479.5]])
    picked = Boxes([[0, 0, 1, 1], [1, 1, 3, 3]], [0.1, 0.2], ["a", "b"]).subset([1])
    assert picked.class_ids == ("b",) and picked.scores.tolist() == [0.2]


def test_validate_reports_each_reason():
    inf, nan = math.inf, math.nan
    xyxy = [
        [10, 10, 50, 50],      # kept
        [nan, 0, 5, 5],        # non_finite
        [0, 0, inf, 5],        # non_finite
        [5, 5, 5, 9],          # non_positive_size
        [9, 5, 3, 9],          # non_positive_size
        [-20, 10, -0.5, 30],   # outside_image (ends on the left border)
        [100, 10, 120, 30],    # outside_image (W = 100: starts past x = 99.5)
        [10, 10, 12, 13],      # too_small (longer side 3 < 4)
        [-10, 10, 1, 11],      # too_small: only 1.5 px of it lies in the image
        [20, 20, 30, 30],      # non_finite (its score is NaN)
    ]
    scores = [0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, nan]
    boxes = Boxes(xyxy, scores, [str(i) for i in range(len(xyxy))])
    kept, idx, dropped = validate_boxes(boxes, (60, 100, 3), min_size=4.0)
    assert box_drop_reasons(boxes, (60, 100, 3), min_size=4.0) == (
        None, "non_finite", "non_finite", "non_positive_size", "non_positive_size", "outside_image",
        "outside_image", "too_small", "too_small", "non_finite")
    assert idx.tolist() == [0]
    assert dropped == {"non_finite": 3, "non_positive_size": 2, "outside_image": 2, "too_small": 2,
                       "duplicate_id": 0, "over_max_detections": 0}
    assert set(dropped) == set(DROP_REASONS)
    np.testing.assert_allclose(kept.xyxy, [[10, 10, 50, 50]])


def test_too_small_measures_the_visible_longer_side():
    boxes = Boxes([[-100, 0, 5.5, 2], [90, 0, 200, 2], [0, 0, 3.9, 1]], [1, 1, 1], ["a", "b", "c"])
    _, idx, dropped = validate_boxes(boxes, (50, 100), min_size=6.0)
    # box 0 shows 6 px (-0.5 .. 5.5); box 1 shows 9.5 px (90 .. 99.5); box 2 is 3.9 px long
    assert idx.tolist() == [0, 1] and dropped["too_small"] == 1


def test_max_detections_keeps_the_best_scores_in_input_order():
    scores = [0.2, 0.9, 0.5, 0.9, 0.1, 0.5]
    boxes = Boxes([[i, 0, i + 10, 10] for i in range(6)], scores, [str(i) for i in range(6)])
    kept, idx, dropped = validate_boxes(boxes, (20, 20), max_detections=3)
    # 0.9, 0.9 and the earlier 0.5 (index 2) win; order stays as in the input
    assert idx.tolist() == [1, 2, 3]
    assert kept.class_ids == ("1", "2", "3") and dropped["over_max_detections"] == 3
    assert box_drop_reasons(boxes, (20, 20), max_detections=3) == (
        "over_max_detections", None, None, None, "over_max_detections", "over_max_detections")


def test_invalid_boxes_do_not_use_up_the_limit():
    boxes = Boxes([[0, 0, math.nan, 5], [0, 0, 5, 5], [1, 1, 6, 6]], [1.0, 0.5, 0.4], ["a", "b", "c"])
    _, idx, dropped = validate_boxes(boxes, (10, 10), max_detections=2)
    assert idx.tolist() == [1, 2] and dropped["non_finite"] == 1 and dropped["over_max_detections"] == 0


def test_kept_boxes_always_pass_the_crop_check():
    rng = np.random.default_rng(0)
    corners = rng.uniform(-50, 150, size=(400, 4))
    boxes = Boxes(corners, rng.uniform(0, 1, 400), [""] * 400)
    kept, idx, dropped = validate_boxes(boxes, (80, 120), min_size=2.0)
    for box in kept.xyxy:
        validate_box(box, (80, 120))
    assert len(idx) + sum(dropped.values()) == 400 and len(idx) > 0


def test_empty_input_and_bad_limits():
    kept, idx, dropped = validate_boxes(Boxes.empty(), (10, 10))
    assert len(kept) == 0 and idx.shape == (0,) and sum(dropped.values()) == 0
    with pytest.raises(ValueError, match="image_shape"):
        validate_boxes(Boxes.empty(), (0, 10))
    with pytest.raises(ValueError, match="min_size"):
        validate_boxes(Boxes.empty(), (10, 10), min_size=-1)
    with pytest.raises(ValueError, match="max_detections"):
        validate_boxes(Boxes.empty(), (10, 10), max_detections=0)


def test_detection_ids_are_read_kept_by_subset_and_default_to_empty():
    msg = make_detection2d_array([[0, 0, 10, 10], [5, 5, 20, 20], [1, 1, 4, 4]])
    for detection, detection_id in zip(msg.detections, ("track-7", "", "b")):
        detection.id = detection_id
    boxes = boxes_from_detection2d_array(cdr_round_trip(msg, DETECTION2D_ARRAY))
    assert boxes.ids == ("track-7", "", "b")
    assert boxes.subset([2, 0]).ids == ("b", "track-7")
    assert Boxes([[0, 0, 1, 1], [0, 0, 2, 2]], [1, 1], ["a", "b"]).ids == ("", "")
    assert Boxes.whole_image((4, 4)).ids == ("",) and Boxes.empty().ids == ()
    table = structured_to_pointcloud2(box_table([(1, 2, 11, 22, 0.5, 3)]), RclpyHeader())
    assert boxes_from_box_table(table).ids == ("",)
    with pytest.raises(ValueError, match="ids"):
        Boxes([[0, 0, 1, 1]], [0.5], ["a"], ["x", "y"])


def test_duplicate_id_drops_the_later_boxes_and_comes_before_the_limit():
    xyxy = [[0, 0, 10, 10], [1, 1, 11, 11], [2, 2, 12, 12], [3, 3, 13, 13], [4, 4, 14, 14],
            [math.nan, 0, 5, 5], [5, 5, 15, 15]]
    ids = ["a", "b", "a", "", "", "c", "c"]
    boxes = Boxes(xyxy, [0.5, 0.6, 0.9, 0.7, 0.8, 0.9, 0.4], [str(i) for i in range(7)], ids)
    # "a" repeats (box 2, although its score is higher); empty ids never clash; box 5 breaks a per-box
    # rule first, so box 6 is the first usable "c" and keeps it
    assert box_drop_reasons(boxes, (40, 40)) == (None, None, "duplicate_id", None, None, "non_finite", None)
    kept, idx, dropped = validate_boxes(boxes, (40, 40), max_detections=4)
    # the duplicate does not use up the limit: 5 usable boxes, the lowest score (box 6, 0.4) is cut
    assert idx.tolist() == [0, 1, 3, 4]
    assert kept.ids == ("a", "b", "", "")
    assert dropped["duplicate_id"] == 1 and dropped["non_finite"] == 1 and dropped["over_max_detections"] == 1
    assert list(DROP_REASONS).index("duplicate_id") == list(DROP_REASONS).index("too_small") + 1


def test_detection2d_array_with_nan_or_negative_sizes_ends_as_named_drops():
    msg = make_detection2d_array([[10, 10, 30, 30], [10, 10, 30, 30], [10, 10, 30, 30], [10, 10, 30, 30]])
    msg.detections[0].bbox.size_x = math.nan
    msg.detections[1].bbox.size_y = -4.0
    msg.detections[2].bbox.size_x = 0.0
    boxes = boxes_from_detection2d_array(cdr_round_trip(msg, DETECTION2D_ARRAY))
    assert box_drop_reasons(boxes, (40, 40)) == ("non_finite", "non_positive_size", "non_positive_size", None)
    _, idx, dropped = validate_boxes(boxes, (40, 40))
    assert idx.tolist() == [3] and dropped["non_finite"] == 1 and dropped["non_positive_size"] == 2
