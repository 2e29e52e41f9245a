"""The demo bag generator (mcap and sqlite3 alike, consistent ground truth) and the demo report folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from starmap_ros.bag.cli import main as cli_main
from starmap_ros.bag.demo_report import build_report
from starmap_ros.bag.reader import BagReader
from starmap_ros.core.geometry import matrix_from_quaternion
from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.pointcloud import pointcloud2_to_structured
from starmap_ros.runtime.input_gate import stamp_to_ns
from test.bag.bag_factory import tiny_model
from training.demo_bag import TOPICS, DemoConfig, write_demo_bag

SMALL = DemoConfig(seconds=0.5, rate=8.0, width=96, height=72, objects=2, seed=4, detections="both")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("demo")
    info = write_demo_bag(root / "mcap_bag", "mcap", SMALL, progress=False)
    write_demo_bag(root / "sqlite_bag", "sqlite3", SMALL, progress=False)
    return root, info


def _by_topic(bag):
    with BagReader(bag) as reader:
        out = {}
        for m in reader.messages(list(reader.topics)):
            out.setdefault(m.topic, []).append(m.msg)
        return out, reader.storage_ids


def test_demo_bag_topics_and_ground_truth(demo):
    root, info = demo
    msgs, storage = _by_topic(root / "mcap_bag")
    assert storage == ["mcap"] and info["frames"] == 4
    assert {t: len(v) for t, v in msgs.items()} == {t: 4 for t in TOPICS.values()}
    categories = info["categories"]
    for image, det, table, poses, kps in zip(msgs[TOPICS["image"]], msgs[TOPICS["detections"]],
                                             msgs[TOPICS["box_table"]], msgs[TOPICS["gt_poses"]],
                                             msgs[TOPICS["gt_keypoints"]]):
        stamp = stamp_to_ns(image.header.stamp)
        assert image.encoding == "rgb8" and (image.width, image.height) == (96, 72)
        assert stamp == stamp_to_ns(det.header.stamp) == stamp_to_ns(poses.header.stamp)
        boxes = boxes_from_detection2d_array(det)
        assert set(boxes.class_ids) <= set(categories) and np.all(boxes.scores == 1.0)
        np.testing.assert_allclose(boxes_from_box_table(table).xyxy, boxes.xyxy, atol=1e-4)
        assert len(poses.poses) == len(boxes)
        for pose in poses.poses:
            q = pose.orientation
            rotation = matrix_from_quaternion([q.x, q.y, q.z, q.w])
            assert np.linalg.det(rotation) == pytest.approx(1.0) and pose.position.z > 0
        points = pointcloud2_to_structured(kps)
        for index, (x0, y0, x1, y1) in enumerate(boxes.xyxy):
            seen = points[(points["object_index"] == index) & (points["score"] > 0)]
            # visible keypoints lie on the object's silhouette box (a pixel of slack for rounding)
            assert np.all((seen["u"] > x0 - 1.5) & (seen["u"] < x1 + 1.5))
            assert np.all((seen["v"] > y0 - 1.5) & (seen["v"] < y1 + 1.5))


def test_mcap_and_sqlite3_demo_bags_hold_the_same_messages(demo):
    root, _ = demo
    a, _ = _by_topic(root / "mcap_bag")
    b, storage = _by_topic(root / "sqlite_bag")
    assert storage == ["sqlite3"]
    for topic in TOPICS.values():
        for x, y in zip(a[topic], b[topic]):
            assert repr(x) == repr(y)


def test_demo_pipeline_and_report(demo, tmp_path):
    root, info = demo
    model = tiny_model(tmp_path)
    bag = root / "mcap_bag"
    common = ["--model", str(model), "--quiet", "--detections-topic", TOPICS["detections"]]
    assert cli_main(["run", str(bag), "--out", str(tmp_path / "run")] + common) == 0
    assert cli_main(["eval", str(tmp_path / "run"), "--gt", str(bag), "--gt-detections-topic",
                     TOPICS["detections"]]) == 0
    assert cli_main(["tune", str(bag), "--gt", str(bag), "--param", "peak_threshold=0.05:0.25:0.1",
                     "--out", str(tmp_path / "tune"), "--gt-detections-topic", TOPICS["detections"]]
                    + common) == 0
    readme = build_report(bag, tmp_path / "run", tmp_path / "tune", tmp_path / "report", overlays=2)
    text = readme.read_text()
    assert "| **all** |" in text and "best: peak_threshold" in text and "overlay_01.png" in text
    for name in ("overlay_00.png", "overlay_01.png", "error_histogram.png", "tune_peak_threshold.png",
                 "starmap_tuned.yaml"):
        assert (tmp_path / "report" / name).stat().st_size > 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["frames"]["processed"] == 4 and summary["objects"]["total"] == info["objects"]
