"""Faults around the node: the publisher restarts, the detector stalls, inference raises for one frame, a
parameter changes during inference, and the node is shut down during inference.

Restart and stall run against one node process with the tiny model; the parameter change and the shutdown
against one node process with a slow model (a random conv stack, about a second per frame) so that they
really happen while inference runs; the inference fault runs in-process with a runner that raises once.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from starmap_ros.ros.diagnostics import IMAGE_DROP_REASONS, diagnostic_array
from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.tools.node_driver import NodeDriver, box_table
from starmap_ros.tools.tiny_model import write_tiny_model
from test.reliability.helpers import GOOD_BOXES, InProcessNode, drop_delta, good_image, open_session
from test.runtime.tiny_model import build_conv_model

TINY_DOMAIN, SLOW_DOMAIN, IN_PROCESS_DOMAIN = 82, 83, 84


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    folder = tmp_path_factory.mktemp("faults_tiny")
    session = open_session(folder, TINY_DOMAIN, write_tiny_model(folder / "tiny.onnx"))
    yield session
    status, log = session.close()
    assert status == 0 and "Traceback" not in log, log


@pytest.mark.slow
def test_publisher_restart_and_replayed_stamps(tiny):
    tiny.answer_good()
    tiny.driver.close()  # the publisher's DDS participant goes away ...
    tiny.driver = NodeDriver(TINY_DOMAIN)  # ... and a new one appears
    tiny.driver.wait_for_node(30.0)
    tiny.answer_good(attempts=10)
    # a restarted bag player sends older stamps again: the node restarts its pairing instead of calling
    # every later frame stale
    since = time.monotonic()
    replayed = time.time_ns() - 30 * 10**9
    for k in range(3):
        stamp = replayed + k * 100_000_000
        tiny.driver.send(tiny.image, box_table(GOOD_BOXES), stamp)
        tiny.sent_images += 1
        tiny.driver.wait_until(
            lambda s=stamp: tiny.driver.answered(s), 10.0, f"an answer to replayed frame {k}"
        )
    warned = tiny.driver.wait_diagnostics(
        lambda d: "stamps jumped back by" in d.values["last_warning"], 10.0, "the stamp-jump warning"
    )
    jump = float(warned.values["last_warning"].split("jumped back by ")[1].split(" s")[0])
    assert warned.received_s >= since and 25.0 < jump <= 30.0, warned.values["last_warning"]
    tiny.answer_good()  # and back to the present: a jump forward is just a newer frame


@pytest.mark.slow
def test_detector_stalls_then_resumes(tiny):
    tiny.answer_good()
    before = tiny.fresh()
    since = time.monotonic()
    for _ in range(20):  # 2 s of images at 10 Hz without detections; the node keeps 10
        tiny.publish(tiny.driver.image_message(tiny.image, tiny.stamps()))
        time.sleep(0.1)
    during = tiny.driver.diagnostics_since(since)
    assert any(d.level == 1 and "no frame was published" in d.message for d in during), [
        d.message for d in during
    ]
    resumed_at = time.monotonic()
    tiny.answer_good()
    assert time.monotonic() - resumed_at < 5.0
    time.sleep(0.6)
    after = tiny.fresh()
    stalled = sum(
        after.count(k) - before.count(k)
        for k in ("dropped_sync_image_overflow", "dropped_sync_image_unmatched")
    )
    assert stalled >= 20 - 1  # every stalled image counted (one may have been lost in transport)
    received = after.count("received_images_total")
    accounted = (
        after.count("frames_total")
        + after.count("pending_images")
        + sum(after.count(f"dropped_{reason}") for reason in IMAGE_DROP_REASONS)
    )
    assert received == accounted, after.values


class FlakyRunner:
    """Wraps a model runner; its ``fail_on``-th call (1-based) raises RuntimeError, the others pass
    through."""

    def __init__(self, runner, fail_on: int):
        self.runner, self.spec, self.fail_on, self.calls = runner, runner.spec, fail_on, 0

    def run(self, batch):
        self.calls += 1
        if self.calls == self.fail_on:
            raise RuntimeError("injected inference fault")
        return self.runner.run(batch)


def test_inference_raising_for_one_frame_fails_that_frame_only(tmp_path):
    from starmap_ros.runtime.session import StarMapSession

    model = write_tiny_model(tmp_path / "tiny.onnx")
    pipeline = StarMapPipeline(FlakyRunner(StarMapSession(model, threads=1), fail_on=1))
    with pytest.raises(RuntimeError, match="injected"):
        pipeline.process(good_image(), GOOD_BOXES)
    assert len(pipeline.process(good_image(), GOOD_BOXES).objects) == 2  # no state left behind

    node = InProcessNode(IN_PROCESS_DOMAIN, model, sync_slop=0.0)
    try:
        node.node._pipeline.runner = FlakyRunner(node.node._pipeline.runner, fail_on=2)
        from builtin_interfaces.msg import Time
        from diagnostic_msgs.msg import DiagnosticStatus

        first = node.feed_good()  # (totals() also starts a new diagnostics period)
        image, detections = node.good_pair()
        node.node._on_detections(detections)
        node.node._on_image(image)
        node.settle()
        status = diagnostic_array(node.node._stats.snapshot(reset=False), Time(), "n", "n").status[0]
        assert status.level == DiagnosticStatus.ERROR and "injected inference fault" in status.message
        assert {kv.key: kv.value for kv in status.values}["dropped_frame_failed"] == "1"
        failed = node.totals()
        assert failed["frames_total"] == first["frames_total"]
        assert drop_delta(first, failed, "frame_failed") == 1
        assert failed["last_error"] == "frame failed: RuntimeError: injected inference fault"
        node.feed_good()  # the next frame works
        node.feed_good()
    finally:
        node.close()


@pytest.fixture(scope="module")
def slow(tmp_path_factory):
    folder = tmp_path_factory.mktemp("faults_slow")
    model = build_conv_model(folder / "slow.onnx", 256, 64, width=128, depth=12)
    session = open_session(folder, SLOW_DOMAIN, model, max_detections=20)
    yield session
    session.close()


EIGHT_BOXES = np.array([[5 + 24 * i, 5, 29 + 24 * i, 29] for i in range(8)], dtype=np.float64)


@pytest.mark.slow
def test_parameter_change_during_inference_applies_to_the_next_frame(slow):
    table = box_table(EIGHT_BOXES)
    before = slow.fresh().count("dropped_box_over_max_detections")
    during = slow.stamps()
    slow.driver.send(slow.image, table, during)
    slow.sent_images += 1
    time.sleep(0.5)  # the frame is in the model now (about a second for 8 crops)
    asked = time.monotonic()
    result = slow.driver.set_parameters(max_detections=1)[0]
    answered_in = time.monotonic() - asked
    assert result.successful and slow.driver.answered(during) is None, "the change came after the frame"
    assert answered_in < 0.5, f"set_parameters took {answered_in:.2f} s during inference"
    slow.driver.wait_until(lambda: slow.driver.answered(during), 30.0, "the frame in progress")
    slow.answer_good(table, wait_s=30.0)
    time.sleep(0.6)
    # the frame in progress kept its settings (8 boxes <= 20); the next one kept 1 of 8
    assert slow.fresh().count("dropped_box_over_max_detections") == before + 7


@pytest.mark.slow
def test_shutdown_during_inference_exits_cleanly(slow):
    assert slow.driver.set_parameters(max_detections=20)[0].successful  # all 8 crops: about a second
    stamp = slow.stamps()
    slow.driver.send(slow.image, box_table(EIGHT_BOXES), stamp)
    time.sleep(0.4)
    assert slow.driver.answered(stamp) is None, "the frame finished before the shutdown"
    started = time.monotonic()
    status = slow.process.stop()
    took = time.monotonic() - started
    log = slow.process.log_text()
    assert status == 0 and took < 10.0, (status, took, log)
    assert "[starmap_node] stopped" in log
    for text in ("Traceback", "frame failed", "Failed to publish", "Exception in thread"):
        assert text not in log, log
