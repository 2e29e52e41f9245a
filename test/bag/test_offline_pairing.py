"""`starmap-bag run` pairs by stamp across the whole bag (a late, out-of-order detections message still pairs),
reads CompressedImage topics like raw ones, writes ~/detections, and uses the bag's CameraInfo as the node does;
``--live-sync`` reproduces the node's synchroniser (and its drop of the late message)."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from starmap_ros.bag import messages
from starmap_ros.bag.cli import main as cli_main
from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.run import RunOptions, run_bag
from starmap_ros.bag.writer import BagWriter
from starmap_ros.core.geometry import matrix_from_quaternion, rotation_error
from starmap_ros.ros.vision_msgs_types import vision_msgs_typestore
from test.bag.bag_factory import (
    CAMERA_INFO,
    DETECTIONS_TOPIC,
    HEIGHT,
    IMAGE_TOPIC,
    PERIOD_NS,
    START_NS,
    WIDTH,
    make_scenes,
    tiny_model,
)

LATE = 2  # the frame whose detections message is logged after every image


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("pairing")
    return tiny_model(root), make_scenes(5, seed=7)


def _bag(path, scenes, image_kind="raw", camera_k=None):
    """Images (raw, or JPEG: ``jpeg_message``), detections with ids "d<frame>_<k>" one period after their image,
    frame LATE's detections at the very end; with ``camera_k`` a CameraInfo before each image."""
    ts = vision_msgs_typestore()
    with BagWriter(path, ts, "mcap") as writer:
        kind = "sensor_msgs/msg/Image" if image_kind == "raw" else "sensor_msgs/msg/CompressedImage"
        writer.add_topic(IMAGE_TOPIC, kind)
        writer.add_topic(DETECTIONS_TOPIC, "vision_msgs/msg/Detection2DArray")
        if camera_k is not None:
            writer.add_topic(CAMERA_INFO, "sensor_msgs/msg/CameraInfo")
        late = None
        for i, scene in enumerate(scenes):
            log_ns = START_NS + i * PERIOD_NS
            hdr = messages.header(ts, scene.stamp_ns)
            if camera_k is not None:
                writer.write(CAMERA_INFO, log_ns, messages.camera_info(ts, hdr, WIDTH, HEIGHT, camera_k))
            image = messages.image(ts, scene.image, hdr) if image_kind == "raw" else jpeg_message(ts, scene.image, hdr)
            writer.write(IMAGE_TOPIC, log_ns + 10, image)
            ids = [f"d{i}_{k}" for k in range(len(scene.boxes))]
            detections = messages.detection_array(ts, hdr, scene.boxes, scene.class_ids, ids=ids)
            if i == LATE:
                late = detections
            else:
                writer.write(DETECTIONS_TOPIC, log_ns + PERIOD_NS // 2, detections)
        writer.write(DETECTIONS_TOPIC, START_NS + len(scenes) * PERIOD_NS, late)
    return path


def jpeg_message(ts, rgb, hdr):
    """A CompressedImage as image_transport writes it (BGR JPEG, format "rgb8; jpeg compressed bgr8"), at
    quality 100 without chroma subsampling: the small coloured blobs keep their colours within a few levels."""
    ok, data = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100,
                                                      cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                                                      cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
    assert ok
    return ts.types["sensor_msgs/msg/CompressedImage"](header=hdr, format="rgb8; jpeg compressed bgr8",
                                                        data=np.asarray(data, np.uint8).reshape(-1))


def _run(bag, out, model, **kwargs):
    return run_bag(bag, out, None, RunOptions(model=str(model), progress=False, **kwargs))


def _records(out):
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]


def test_late_detections_pair_by_stamp_and_live_sync_drops_them(setup, tmp_path):
    model, scenes = setup
    bag = _bag(tmp_path / "raw", scenes)
    frames = _run(bag, tmp_path / "r", model)["frames"]
    assert frames["processed"] == len(scenes) and frames["skipped"] == {} and frames["accounted"]
    records = _records(tmp_path / "r")
    assert sorted({r["frame"] for r in records}) == list(range(len(scenes)))
    late = [r for r in records if r["frame"] == LATE]
    assert [r["box"] for r in late] == scenes[LATE].boxes.tolist()  # its own boxes, not a neighbour's
    # the node's live synchroniser: the late message comes after image LATE was given up
    status = cli_main(["run", str(bag), "--out", str(tmp_path / "live"), "--model", str(model), "--quiet",
                       "--live-sync"])
    assert status == 0
    live = json.loads((tmp_path / "live" / "summary.json").read_text())
    assert live["inputs"]["pairing"] == "live_sync"
    assert live["frames"]["skipped"] == {"sync_image_unmatched": 1} and live["frames"]["accounted"]
    assert live["frames"]["gate"]["sync_detections_stale"] == 1
    assert LATE not in {r["frame"] for r in _records(tmp_path / "live")}


def test_compressed_images_give_the_raw_poses_within_jpeg_noise(setup, tmp_path):
    model, scenes = setup
    _run(_bag(tmp_path / "raw", scenes), tmp_path / "r", model)
    summary = _run(_bag(tmp_path / "jpeg", scenes, "jpeg"), tmp_path / "j", model)
    assert summary["inputs"]["image_type"] == "sensor_msgs/msg/CompressedImage"
    assert summary["frames"]["processed"] == len(scenes)
    raw, jpeg = _records(tmp_path / "r"), _records(tmp_path / "j")
    assert [(r["frame"], r["detection_index"]) for r in raw] == [(r["frame"], r["detection_index"]) for r in jpeg]
    compared = 0
    for a, b in zip(raw, jpeg):
        assert a["status"] == b["status"]
        if a["quaternion"] is not None:
            error = rotation_error(matrix_from_quaternion(a["quaternion"]), matrix_from_quaternion(b["quaternion"]))
            assert np.rad2deg(error) < 3.0, (a["frame"], np.rad2deg(error))
            compared += 1
    assert compared >= len(scenes)


def test_detections_topic_carries_ids_in_input_order(setup, tmp_path):
    model, scenes = setup
    summary = _run(_bag(tmp_path / "raw", scenes), tmp_path / "r", model)
    assert summary["output"]["topics"]["/starmap_node/detections"] == len(scenes)
    with BagReader(tmp_path / "r" / "bag") as reader:
        arrays = [m.msg for m in reader.messages(["/starmap_node/detections"])]
    by_stamp = {a.header.stamp.sec * 10**9 + a.header.stamp.nanosec: a for a in arrays}
    for i, scene in enumerate(scenes):
        array = by_stamp[scene.stamp_ns]
        assert [d.id for d in array.detections] == [f"d{i}_{k}" for k in range(len(scene.boxes))]
        assert [d.results[0].hypothesis.class_id for d in array.detections] == scene.class_ids


def test_bag_camera_info_gives_perspective_crops_and_bad_ones_fall_back(setup, tmp_path):
    model, scenes = setup
    good = [[60.0, 0.0, WIDTH / 2], [0.0, 60.0, HEIGHT / 2], [0.0, 0.0, 1.0]]
    params = tmp_path / "p.yaml"
    params.write_text("starmap_node:\n  ros__parameters:\n    use_camera_info: true\n")
    summary = run_bag(_bag(tmp_path / "cam", scenes, camera_k=good), tmp_path / "rc", params,
                      RunOptions(model=str(model), progress=False))
    assert summary["frames"]["camera"] == {"perspective": len(scenes)}
    records = _records(tmp_path / "rc")
    assert all(r["crop"]["center"] for r in records)
    zero = [[0.0] * 3] * 3  # an uncalibrated driver
    summary = run_bag(_bag(tmp_path / "zero", scenes, camera_k=zero), tmp_path / "rz", params,
                      RunOptions(model=str(model), progress=False))
    frames = summary["frames"]
    assert frames["camera"] == {"affine": len(scenes), "camera_info_fallback_bad_focal_length": len(scenes)}
    assert "no positive focal lengths" in frames["examples"]["camera_info_fallback_bad_focal_length"]
    assert frames["processed"] == len(scenes)
