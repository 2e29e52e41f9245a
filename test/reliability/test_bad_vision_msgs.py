"""Bad vision_msgs detections through the real node (issue 16's catalogue rows): a Detection2DArray with NaN or
negative sizes and a duplicate detection id in one frame. Each bad box is dropped with its named, counted
reason, the rest of the frame is processed, and the node answers the next good frame. In-process node
(``helpers.InProcessNode``, its callbacks, input gate, worker and counters) on its own domain.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from test.reliability.helpers import GOOD_BOXES, InProcessNode, drop_delta, good_image, image_message
from test.ros.vision_msgs_defs import rclpy_vision_msgs

DOMAIN_ID = 86  # unique among the tests (grep DOMAIN_ID)


@pytest.fixture(scope="module")
def vision_node(model):
    rclpy_vision_msgs()  # fails under make test when the build is missing, skips elsewhere
    running = InProcessNode(DOMAIN_ID, model, sync_slop=0.0, detections_type="vision_msgs")
    yield running
    running.close()


def detections(stamp_ns: int, boxes: list[tuple[float, float, float, float]], ids: list[str]):
    """An rclpy vision_msgs/Detection2DArray: boxes as (centre x, centre y, size x, size y) image px."""
    msgs = rclpy_vision_msgs()
    array = msgs.Detection2DArray()
    array.header.stamp.sec, array.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    array.header.frame_id = "camera_optical_frame"
    for (cx, cy, sx, sy), detection_id in zip(boxes, ids):
        detection = msgs.Detection2D(id=detection_id)
        detection.header = array.header
        detection.bbox.center.position.x, detection.bbox.center.position.y = cx, cy
        detection.bbox.size_x, detection.bbox.size_y = sx, sy
        detection.results.append(msgs.ObjectHypothesisWithPose(
            hypothesis=msgs.ObjectHypothesis(class_id="box", score=0.9)))
        array.detections.append(detection)
    return array


GOOD = [((x0 + x1) / 2, (y0 + y1) / 2, x1 - x0, y1 - y0) for x0, y0, x1, y1 in GOOD_BOXES]
CASES = {
    "nan_size": ([GOOD[0], (60.0, 60.0, math.nan, 30.0)], ["a", "b"], "box_non_finite"),
    "negative_size": ([GOOD[0], (60.0, 60.0, -20.0, 30.0)], ["a", "b"], "box_non_positive_size"),
    "duplicate_id": ([GOOD[0], GOOD[1]], ["same", "same"], "box_duplicate_id"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_detection_is_dropped_named_and_counted_and_the_node_goes_on(vision_node, case):
    boxes, ids, reason = CASES[case]
    stamp = vision_node.stamps()
    before = vision_node.totals()
    after = vision_node.feed(image_message(good_image(), stamp), detections(stamp, boxes, ids))
    assert drop_delta(before, after, reason) == 1, after["drops_total"]
    assert after["frames_total"] == before["frames_total"] + 1  # the frame's other box was processed
    good = vision_node.stamps()
    final = vision_node.feed(image_message(good_image(), good), detections(good, GOOD, ["p", "q"]))
    assert final["frames_total"] == after["frames_total"] + 1
    assert final["drops_total"] == after["drops_total"]  # nothing dropped in the good frame


def test_real_rclpy_detections_keep_their_ids_and_corners():
    """The converter on rclpy's own vision_msgs classes (the unit tests use rosbags ones): ids and corners."""
    from starmap_ros.ros.detection_messages import boxes_from_detection2d_array

    boxes = boxes_from_detection2d_array(detections(1, GOOD, ["zeta", "alpha"]))
    assert boxes.ids == ("zeta", "alpha") and boxes.class_ids == ("box", "box")
    np.testing.assert_allclose(boxes.xyxy, GOOD_BOXES)
