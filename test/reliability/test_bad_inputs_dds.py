"""The catalogue's DDS subset: ONE node process fed bad inputs in sequence over loopback.

A module-scoped fixture starts ``python -m starmap_ros.ros.node`` once (box-table detections, the tiny model, the
Fast DDS profile, diagnostics every 0.5 s, exact stamp pairing) and a ``NodeDriver`` in this process. Each
test publishes one kind of bad input, then checks that a good frame still gets an answer on ~/poses and that
/diagnostics counts the drop under the right reason; the last test checks that every image the node received
is accounted for. Tests run in file order but each stands alone (``-k`` works).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from starmap_ros.ros.diagnostics import IMAGE_DROP_REASONS
from starmap_ros.tools.node_driver import box_table
from starmap_ros.tools.tiny_model import write_tiny_model
from test.reliability.helpers import (
    GOOD_BOXES,
    DdsSession,
    open_session,
    raw_image,
    wrong_fields_table_message,
)

DOMAIN_ID = 80
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dds(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dds_catalogue")
    session = open_session(folder, DOMAIN_ID, write_tiny_model(folder / "tiny.onnx"), max_detections=20)
    yield session
    status, log = session.close()
    assert status == 0 and "Traceback" not in log, log


def _bad_image_case(dds: DdsSession, make, text: str) -> None:
    def publish():
        stamp = dds.stamps()
        dds.publish(make(stamp), dds.driver.detections_message(box_table(GOOD_BOXES), stamp))

    diag = dds.until_counted(publish, "dropped_bad_image")
    assert text in diag.values["last_error"], diag.values["last_error"]
    dds.answer_good()


def test_unsupported_encoding(dds):
    _bad_image_case(
        dds, lambda t: raw_image(t, 2, 2, "yuv422", 4, bytes(8)), "unsupported image encoding 'yuv422'"
    )


def test_zero_size_image(dds):
    _bad_image_case(dds, lambda t: raw_image(t, 0, 0, "rgb8", 0, b""), "both must be positive")


def test_data_shorter_than_declared(dds):
    _bad_image_case(dds, lambda t: raw_image(t, 480, 640, "rgb8", 1920, bytes(5000)), "truncated")


def test_sixteen_bit_big_endian_image(dds):
    _bad_image_case(dds, lambda t: raw_image(t, 4, 4, "mono16", 8, bytes(32), bigendian=1), "16-bit")


@pytest.mark.parametrize("case", ["zero_stamp", "future_stamp"])
def test_bad_stamp(dds, case):
    key = f"dropped_image_{case}"
    before = dds.fresh().count(key)
    stamp = 0 if case == "zero_stamp" else time.time_ns() + 3600 * 10**9
    dds.publish(
        dds.driver.image_message(dds.image, stamp),
        dds.driver.detections_message(box_table(GOOD_BOXES), stamp),
    )
    dds.answer_good()  # after a future pair had paired, every later frame would be stale
    diag = dds.wait_count(key, before + 1)
    assert "header stamp" in diag.values["last_warning"]


def test_bad_boxes_are_counted_and_the_frame_answered(dds):
    before = dds.fresh()
    boxes = np.vstack(
        [GOOD_BOXES[:1], [[np.nan, 1, 5, 5], [1, 1, np.inf, 5], [60, 10, 20, 50], [500, 500, 560, 560]]]
    )
    _, poses = dds.answer_good(box_table(boxes))
    assert poses == 5  # one pose per detection, rejected ones with the zero quaternion
    diag = dds.wait_count("dropped_box_outside_image", before.count("dropped_box_outside_image") + 1)
    assert diag.count("dropped_box_non_finite") == before.count("dropped_box_non_finite") + 2
    assert diag.count("dropped_box_non_positive_size") == before.count("dropped_box_non_positive_size") + 1


def test_thousands_of_boxes_capped_and_counted(dds):
    before = dds.fresh().count("dropped_box_over_max_detections")
    rng = np.random.default_rng(5)
    corners = rng.uniform([0, 0], [150, 70], (3000, 2))
    table = box_table(np.hstack([corners, corners + 30.0]), rng.uniform(0.1, 1.0, 3000))
    _, poses = dds.answer_good(table)
    assert poses == 3000
    dds.wait_count("dropped_box_over_max_detections", before + 2980)
    dds.answer_good()


def test_empty_detections_answered_empty(dds):
    _, poses = dds.answer_good(box_table(np.zeros((0, 4))))
    assert poses == 0


def test_box_table_without_the_needed_fields(dds):
    def publish():
        stamp = dds.stamps()
        dds.publish(dds.driver.image_message(dds.image, stamp), wrong_fields_table_message(stamp))

    diag = dds.until_counted(publish, "dropped_bad_detections")
    assert "lacks the field(s)" in diag.values["last_error"]
    dds.answer_good()


def test_images_without_detections(dds):
    before = dds.fresh().count("dropped_sync_image_overflow")
    since = time.monotonic()
    for _ in range(16):  # sync_queue_size is 10
        dds.publish(dds.driver.image_message(dds.image, dds.stamps()))
        time.sleep(0.1)
    dds.wait_count("dropped_sync_image_overflow", before + 5)
    stalled = [d for d in dds.driver.diagnostics_since(since) if "no frame was published" in d.message]
    assert stalled and stalled[0].level == 1  # WARN while images arrive without detections
    dds.answer_good()


def test_detections_without_images(dds):
    before = dds.fresh().count("dropped_sync_detections_overflow")
    for _ in range(16):
        dds.publish(None, dds.driver.detections_message(box_table(GOOD_BOXES), dds.stamps()))
        time.sleep(0.1)  # the node's input history is 5 deep (sensor-data QoS): no bursts
    dds.wait_count("dropped_sync_detections_overflow", before + 5)
    dds.answer_good()


def test_bad_parameters_rejected_at_run_time(dds):
    results = dds.driver.set_parameters(peak_threshold=5.0)
    assert not results[0].successful and "out of range" in results[0].reason
    results = dds.driver.set_parameters(max_detections="all")
    assert not results[0].successful and "Wrong parameter type" in results[0].reason
    results = dds.driver.set_parameters(solver="ransac")
    assert not results[0].successful and "solver" in results[0].reason
    dds.answer_good()


def test_every_received_image_is_accounted_for(dds):
    dds.answer_good()
    time.sleep(0.6)
    diag = dds.fresh()
    received = diag.count("received_images_total")
    dropped = sum(diag.count(f"dropped_{reason}") for reason in IMAGE_DROP_REASONS)
    assert received == diag.count("frames_total") + dropped + diag.count("pending_images"), diag.values
    assert 0 < received <= dds.sent_images
