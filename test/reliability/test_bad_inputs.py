"""The catalogue of bad inputs, part one: images and detections (docs/reliability.md lists every case).

Each case checks the named error or warning where it is raised (conversion, pipeline) and, through the real node
running in this process (``helpers.InProcessNode``, the module fixture of conftest.py: its callbacks, input gate,
worker and counters), that the drop is counted with its reason and that the next good frame is processed.
Stamps, the model and the parameters are in test_bad_startup_and_stamps.py; the DDS subset in
test_bad_inputs_dds.py.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

from starmap_ros.core.boxes import Boxes, validate_boxes
from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.image_codec import ImageConversionError, image_to_array
from starmap_ros.ros.pointcloud import PointCloudError
from starmap_ros.runtime.pipeline import DecodeConfig
from test.reliability import helpers
from test.reliability.helpers import (
    GOOD_BOXES,
    boxes_message,
    drop_delta,
    good_image,
    image_message,
    raw_image,
)

# --- images ------------------------------------------------------------------------------------------------
BAD_IMAGES = {  # case: (message(stamp), text the error must contain)
    "zero_size": (lambda t: raw_image(t, 0, 0, "rgb8", 0, b""), "both must be positive"),
    "zero_width": (lambda t: raw_image(t, 10, 0, "rgb8", 0, b""), "both must be positive"),
    "step_shorter_than_row": (
        lambda t: raw_image(t, 4, 4, "rgb8", 6, bytes(48)),
        "shorter than width*channels",
    ),
    "data_shorter_than_declared": (lambda t: raw_image(t, 480, 640, "rgb8", 1920, bytes(1000)), "truncated"),
    "unsupported_encoding": (
        lambda t: raw_image(t, 2, 2, "yuv422", 4, bytes(8)),
        "unsupported image encoding 'yuv422'",
    ),
    "bayer_encoding": (lambda t: raw_image(t, 2, 2, "bayer_rggb8", 2, bytes(4)), "supported encodings are"),
    "empty_encoding": (lambda t: raw_image(t, 2, 2, "", 6, bytes(12)), "unsupported image encoding ''"),
    "sixteen_bit": (lambda t: raw_image(t, 4, 4, "mono16", 8, bytes(32)), "16-bit"),
    "sixteen_bit_big_endian": (lambda t: raw_image(t, 4, 4, "rgb16", 24, bytes(96), bigendian=1), "16-bit"),
}


@pytest.mark.parametrize("case", sorted(BAD_IMAGES))
def test_bad_image_is_named_counted_and_the_node_goes_on(node, case):
    make, text = BAD_IMAGES[case]
    with pytest.raises(ImageConversionError, match=text.replace("*", r"\*")):
        image_to_array(make(1))
    before = node.totals()
    stamp = node.stamps()
    after = node.feed(make(stamp), boxes_message(GOOD_BOXES, stamp))
    assert drop_delta(before, after, "bad_image") == 1
    assert after["last_error"].startswith("image rejected:") and text in after["last_error"]
    node.feed_good()


UNUSUAL_IMAGES = {  # accepted: the node must process them
    "big_endian_flag_on_8_bit": dict(is_bigendian=1),
    "padded_rows_odd_step": "padded",
    "upper_case_encoding": dict(encoding="RGB8"),
}


@pytest.mark.parametrize("case", sorted(UNUSUAL_IMAGES))
def test_unusual_but_valid_image_is_processed(node, case):
    image, stamp = good_image(), node.stamps()
    if UNUSUAL_IMAGES[case] == "padded":
        step = image.shape[1] * 3 + 1
        rows = np.zeros((image.shape[0], step), np.uint8)
        rows[:, :-1] = image.reshape(image.shape[0], -1)
        msg = raw_image(stamp, image.shape[0], image.shape[1], "rgb8", step, rows.tobytes())
    else:
        msg = image_message(image, stamp, **UNUSUAL_IMAGES[case])
    np.testing.assert_array_equal(image_to_array(msg), image)
    before = node.totals()
    after = node.feed(msg, boxes_message(GOOD_BOXES, stamp))
    assert after["frames_total"] == before["frames_total"] + 1


def _big_scene(height=6000, width=8000):
    image = np.zeros((height, width, 3), np.uint8)
    box = np.array([7000.0, 5000.0, 7640.0, 5640.0])
    for u, v in ((7100, 5100), (7500, 5150), (7300, 5400), (7120, 5550), (7560, 5560)):
        image[v : v + 60, u : u + 60] = (255, 120, 60)
    return image, box


def test_8000x6000_image_is_processed_in_image_pixels(node, pipeline):
    image, box = _big_scene()
    start = time.perf_counter()
    frame = pipeline.process(image, Boxes(box[None], np.ones(1), ("0",)))
    elapsed = time.perf_counter() - start
    xy = frame.objects[0].keypoints_xy
    assert len(xy) >= 3 and elapsed < 5.0
    assert np.all((xy >= box[:2]) & (xy <= box[2:])), xy  # keypoints land inside the box, in image px
    stamp = node.stamps()
    before = node.totals()
    after = node.feed(image_message(image, stamp), boxes_message(box[None], stamp))
    assert after["frames_total"] == before["frames_total"] + 1


# --- detections --------------------------------------------------------------------------------------------
BAD_BOXES = {  # case: (box, score, drop reason)
    "nan_corner": ([np.nan, 10, 50, 50], 0.9, "non_finite"),
    "infinite_corner": ([10, 10, np.inf, 50], 0.9, "non_finite"),
    "nan_score": ([10, 10, 50, 50], np.nan, "non_finite"),
    "infinite_score": ([10, 10, 50, 50], -np.inf, "non_finite"),
    "negative_size": ([60, 10, 20, 50], 0.9, "non_positive_size"),
    "zero_size": ([30, 30, 30, 60], 0.9, "non_positive_size"),
    "fully_outside_image": ([500, 500, 560, 560], 0.9, "outside_image"),
    "fully_left_of_image": ([-90, 10, -30, 50], 0.9, "outside_image"),
    "below_min_box_size": ([10, 10, 12, 12], 0.9, "too_small"),
}


@pytest.mark.parametrize("case", sorted(BAD_BOXES))
def test_bad_box_is_dropped_with_its_reason_and_the_rest_processed(node, pipeline, case):
    box, score, reason = BAD_BOXES[case]
    boxes = np.vstack([GOOD_BOXES[:1], [box]])
    scores = np.array([0.8, score])
    frame = pipeline.process(good_image(), Boxes(boxes, scores, ("0", "0")))
    assert frame.dropped[reason] == 1 and sum(frame.dropped.values()) == 1
    assert [o.status.startswith("rejected_box:") for o in frame.objects] == [False, True]
    assert frame.objects[1].status == "rejected_box:" + reason
    stamp = node.stamps()
    before = node.totals()
    after = node.feed(image_message(good_image(), stamp), boxes_message(boxes, stamp, scores))
    assert drop_delta(before, after, "box_" + reason) == 1
    assert after["frames_total"] == before["frames_total"] + 1  # the frame itself is answered


def test_empty_detections_give_an_empty_answer(node, pipeline):
    assert pipeline.process(good_image(), Boxes.empty()).objects == []
    stamp = node.stamps()
    before = node.totals()
    after = node.feed(image_message(good_image(), stamp), helpers.table_message(helpers.empty_table(), stamp))
    assert (
        after["frames_total"] == before["frames_total"] + 1 and after["drops_total"] == before["drops_total"]
    )


def test_thousands_of_boxes_are_capped_by_max_detections_and_counted(node, pipeline):
    rng = np.random.default_rng(3)
    corners = rng.uniform([0, 0], [150, 70], (3000, 2))
    boxes = np.hstack([corners, corners + rng.uniform(20, 50, (3000, 2))])
    scores = rng.uniform(0.1, 1.0, 3000)
    start = time.perf_counter()
    frame = pipeline.process(
        good_image(), Boxes(boxes, scores, ("0",) * 3000), DecodeConfig(max_detections=20)
    )
    assert time.perf_counter() - start < 10.0
    kept = [o for o in frame.objects if not o.status.startswith("rejected_box:")]
    assert len(frame.objects) == 3000 and len(kept) == 20
    assert frame.dropped["over_max_detections"] == 2980
    assert min(o.detection_score for o in kept) >= np.sort(scores)[-20]  # the 20 best scores are kept
    stamp = node.stamps()
    before = node.totals()
    after = node.feed(image_message(good_image(), stamp), boxes_message(boxes, stamp, scores))
    assert drop_delta(before, after, "box_over_max_detections") == 2980
    node.feed_good()


BAD_TABLES = {
    "box_table_missing_fields": (lambda t: helpers.wrong_fields_table_message(t), "lacks the field(s)"),
    "box_table_truncated": (lambda t: _truncated(boxes_message(GOOD_BOXES, t)), "truncated"),
    "box_table_unknown_datatype": (lambda t: _unknown_type(boxes_message(GOOD_BOXES, t)), "unknown datatype"),
    "box_table_field_past_point_step": (
        lambda t: _field_offset(boxes_message(GOOD_BOXES, t)),
        "does not fit in point_step",
    ),
}


def _truncated(msg):
    msg.data = msg.data[: len(msg.data) // 2]
    return msg


def _unknown_type(msg):
    msg.fields[0].datatype = 42
    return msg


def _field_offset(msg):
    msg.fields[0].offset = 1000
    return msg


@pytest.mark.parametrize("case", sorted(BAD_TABLES))
def test_bad_box_table_is_named_counted_and_the_node_goes_on(node, case):
    make, text = BAD_TABLES[case]
    with pytest.raises(PointCloudError, match=text.replace("(", r"\(").replace(")", r"\)")):
        boxes_from_box_table(make(1))
    stamp = node.stamps()
    before = node.totals()
    after = node.feed(image_message(good_image(), stamp), make(stamp))
    assert drop_delta(before, after, "bad_detections") == 1
    assert after["last_error"].startswith("detections rejected:") and text in after["last_error"]
    node.feed_good()


def _detection(cx, cy, w, h, score=0.9, theta=0.0):
    hypothesis = SimpleNamespace(hypothesis=SimpleNamespace(class_id="box", score=score))
    bbox = SimpleNamespace(
        center=SimpleNamespace(position=SimpleNamespace(x=cx, y=cy), theta=theta), size_x=w, size_y=h
    )
    return SimpleNamespace(bbox=bbox, results=[hypothesis])


def test_detection2d_array_of_another_layout_is_named():
    old_layout = SimpleNamespace(
        detections=[
            SimpleNamespace(
                bbox=SimpleNamespace(center=SimpleNamespace(x=1.0, y=2.0, theta=0.0), size_x=4.0, size_y=4.0),
                results=[],
            )
        ]
    )  # vision_msgs 3.x: center.x
    with pytest.raises(ValueError, match="vision_msgs 4.x"):
        boxes_from_detection2d_array(old_layout)
    with pytest.raises(ValueError, match="without 'detections'"):
        boxes_from_detection2d_array(SimpleNamespace(boxes=[]))


def test_detection2d_array_with_nan_and_infinite_values_drops_those_boxes():
    msg = SimpleNamespace(
        detections=[
            _detection(50, 50, 20, 20),
            _detection(np.nan, 50, 20, 20),
            _detection(50, 50, np.inf, 20),
            _detection(50, 50, 20, 20, theta=np.nan),
            _detection(50, 50, 20, 20, score=np.nan),
        ]
    )
    boxes = boxes_from_detection2d_array(msg)
    _, kept, dropped = validate_boxes(boxes, (120, 200))
    assert (
        kept.tolist() == [0, 3] and dropped["non_finite"] == 3
    )  # a NaN theta is read as an axis-aligned box
