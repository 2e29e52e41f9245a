"""The node's confidence and temporal filter over DDS (issue 17): ~/detections scores and covariance equal the
offline FrameRefiner's, min_confidence set through the parameter service hides estimates in ~/poses and
~/detections (counted in /diagnostics), and temporal_filter so3 set at run time gives, frame by frame, the
offline refiner's filtered orientations, smoother than the raw ones. Run under the DDS lock
(flock /tmp/starmap_dds.lock ...).

The node runs in this process (the real StarMapNode on its own context, spun by an executor thread) with the
tiny ONNX model and the shipped confidence JSON copied beside it; the test talks to it only through DDS
messages and its parameter service (``NodeDriver``).
"""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest

from starmap_ros.core.geometry import matrix_from_quaternion, rotation_error
from starmap_ros.ros.dds_env import dds_environment
from starmap_ros.ros.detection_messages import boxes_from_box_table
from starmap_ros.ros.node import StarMapNode
from starmap_ros.runtime.package_files import find_package_file
from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.runtime.refine import FrameRefiner, RefineConfig
from starmap_ros.runtime.session import StarMapSession
from starmap_ros.tools.node_driver import NodeDriver, box_table
from test.bag.test_run_refine import still_scenes
from test.ros.spun_node import SpunNode
from test.ros.vision_msgs_defs import rclpy_vision_msgs

DOMAIN_ID = 71  # unique among the tests (grep DOMAIN_ID)
SHIPPED_CONFIDENCE = "models/starmap_default.confidence.json"
FRAMES = 5


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """The tiny model with the shipped confidence model beside it (``<stem>.confidence.json``)."""
    from test.bag.bag_factory import tiny_model

    rclpy_vision_msgs()  # ~/detections needs vision_msgs (built by make vision-msgs)
    root = tmp_path_factory.mktemp("refine_node")
    path = tiny_model(root)
    shutil.copy(find_package_file(SHIPPED_CONFIDENCE), root / "tiny.confidence.json")
    return path


@pytest.fixture
def dds_env(monkeypatch):
    for key, value in dds_environment(DOMAIN_ID).items():
        if key.startswith(("ROS_", "FAST")):
            monkeypatch.setenv(key, value)


@pytest.fixture
def session(dds_env, model):
    """(node, driver, ~/detections inbox, ~/poses inbox) with the node subscribed."""
    from geometry_msgs.msg import PoseArray
    from vision_msgs.msg import Detection3DArray

    spun = SpunNode(StarMapNode, {"model_path": str(model), "detections_type": "box_table", "class_names": "box",
                     "sync_slop": 0.0, "threads": 1, "diagnostics_period": 0.3}, DOMAIN_ID)
    driver = NodeDriver(DOMAIN_ID)
    try:
        detections, poses = (driver.subscribe(Detection3DArray, "/starmap_node/detections"),
                             driver.subscribe(PoseArray, "/starmap_node/poses"))
        driver.wait_for_node(30.0)
        yield spun.node, driver, detections, poses
    finally:
        driver.close()
        spun.close()


def exchange(driver, inbox, image, boxes, attempts: int = 5, wait_s: float = 5.0):
    """Send one frame (retrying with a new stamp when best effort loses it: a lost frame never reached the
    node, so its tracks are unchanged) until ``inbox`` holds the answer; (stamp ns, the answer)."""
    table = box_table(boxes)
    for _ in range(attempts):
        stamp = driver.send(image, table)
        try:
            answer = driver.wait_until(lambda s=stamp: inbox.by_stamp().get(s), wait_s, f"the answer to {stamp}")
            return stamp, answer[0]
        except TimeoutError:
            continue
    raise AssertionError(f"no answer after {attempts} tries")


def offline(model, refiner: FrameRefiner, frames):
    """[(raw FrameResult, refined FrameResult)] for (image, boxes, stamp) frames, as the node computes them:
    the boxes read back from the box table it was sent."""
    from starmap_ros.tools.node_driver import stamped_box_table

    pipeline = StarMapPipeline(StarMapSession(model, threads=1), class_names={"0": "box"})
    out = []
    for image, boxes, stamp in frames:
        given = boxes_from_box_table(stamped_box_table(box_table(boxes), stamp))
        raw = pipeline.process(image, given)
        out.append((raw, refiner.refine(raw, given, stamp)))
    return out


def quaternion_list(pose_array) -> list:
    return [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in pose_array.poses]


def angle(q1, q2) -> float:
    return float(rotation_error(matrix_from_quaternion(q1), matrix_from_quaternion(q2)))


def test_detections_score_is_the_confidence_and_min_confidence_hides_estimates(session, model):
    node, driver, detections, poses = session
    scene = still_scenes(1)[0]
    stamp, array = exchange(driver, detections, scene.image, scene.boxes)
    (_, want), = offline(model, FrameRefiner.for_model(model), [(scene.image, scene.boxes, stamp)])
    assert all(o.confidence is not None for o in want.objects)
    assert [d.results[0].hypothesis.score for d in array.detections] == \
        pytest.approx([o.confidence for o in want.objects], abs=1e-9)
    for detection, obj in zip(array.detections, want.objects):
        block = np.asarray(detection.results[0].pose.covariance).reshape(6, 6)[3:, 3:]
        np.testing.assert_allclose(block, obj.rotation_covariance, atol=1e-12)
    status = driver.wait_diagnostics(lambda d: "confidence_model" in d.values, 10.0, "the confidence model")
    assert status.values["confidence_model"] == str(model.with_name("tiny.confidence.json"))

    rejected = driver.set_parameters(min_confidence=1.5)[0]
    assert not rejected.successful and "min_confidence" in rejected.reason, rejected.reason
    assert driver.set_parameters(min_confidence=0.99)[0].successful
    stamp, array = exchange(driver, detections, scene.image, scene.boxes)
    pose_array = driver.wait_until(lambda: poses.by_stamp().get(stamp), 5.0, "~/poses")[0]
    assert quaternion_list(pose_array) == [(0.0, 0.0, 0.0, 0.0)] * len(scene.boxes)  # "no estimate"
    for detection in array.detections:
        assert detection.results[0].hypothesis.score == 0.0
        assert list(np.asarray(detection.results[0].pose.covariance).reshape(6, 6).diagonal()[3:]) == [-1.0] * 3
    driver.wait_diagnostics(lambda d: int(d.values.get("low_confidence_total", 0)) >= len(scene.boxes), 10.0,
                            "low_confidence_total counting the hidden estimates")


def test_so3_filter_set_at_run_time_matches_the_offline_refiner_and_smooths(session, model):
    node, driver, _, poses = session
    assert driver.set_parameters(temporal_filter="so3")[0].successful
    sent = []
    for scene in still_scenes(FRAMES, seed=1):
        stamp, answer = exchange(driver, poses, scene.image, scene.boxes)
        sent.append(((scene.image, scene.boxes, stamp), quaternion_list(answer)))
        time.sleep(0.01)
    expected = offline(model, FrameRefiner.for_model(model, RefineConfig(temporal_filter="so3")),
                       [frame for frame, _ in sent])
    for (_, got), (_, refined) in zip(sent, expected):
        assert len(got) == len(refined.objects)
        for q, obj in zip(got, refined.objects):
            assert angle(q, obj.quaternion) < 1e-6
    raw_steps, filtered_steps = [], []
    for (previous, _), (current, _) in zip(expected, expected[1:]):  # the pipeline's own (unfiltered) output
        raw_steps += [angle(a.quaternion, b.quaternion) for a, b in zip(previous.objects, current.objects)]
    for (_, previous), (_, current) in zip(sent, sent[1:]):
        filtered_steps += [angle(a, b) for a, b in zip(previous, current)]
    assert np.median(filtered_steps) < 0.5 * np.median(raw_steps), (filtered_steps, raw_steps)
