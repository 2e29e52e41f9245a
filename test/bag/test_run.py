"""`starmap-bag run`: same results as the pipeline called directly, mcap = sqlite3, every frame accounted for,
bad inputs counted or reported clearly."""

from __future__ import annotations

import json

import numpy as np
import pytest

from starmap_ros.bag import messages
from starmap_ros.bag.cli import main as cli_main
from starmap_ros.bag.params import ParamsError
from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.run import RunOptions, run_bag
from starmap_ros.bag.storage import BagError
from starmap_ros.bag.writer import BagWriter
from starmap_ros.core.boxes import Boxes
from starmap_ros.ros.diagnostics import IMAGE_DROP_REASONS
from starmap_ros.ros.result_messages import PinholeCamera, pose_array_message
from starmap_ros.ros.vision_msgs_types import vision_msgs_typestore
from starmap_ros.runtime.flip_test import FlipTestRunner
from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.runtime.session import StarMapSession
from test.bag.bag_factory import DETECTIONS_TOPIC, IMAGE_TOPIC, make_scenes, tiny_model, write_bag


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    root = tmp_path_factory.mktemp("run")
    model = tiny_model(root)
    scenes = make_scenes(5, seed=3)
    return root, model, scenes


def _run(bag, out, model, params=None, **kwargs):
    return run_bag(bag, out, params, RunOptions(model=str(model), progress=False, **kwargs))


def _records(out):
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]


def test_results_reproduce_the_pipeline_exactly(setup, tmp_path):
    root, model, scenes = setup
    bag = write_bag(tmp_path / "in", scenes)
    summary = _run(bag, tmp_path / "out", model)
    assert summary["frames"]["processed"] == len(scenes) and summary["frames"]["accounted"]
    pipeline = StarMapPipeline(StarMapSession(model, threads=2))
    records = _records(tmp_path / "out")
    expected = []
    for scene in scenes:
        frame = pipeline.process(scene.image, Boxes(scene.boxes, np.ones(len(scene.boxes)), scene.class_ids))
        expected += [(scene.stamp_ns, obj) for obj in frame.objects]
    assert len(records) == len(expected) > 0
    for record, (stamp, obj) in zip(records, expected):
        assert record["stamp_ns"] == stamp and record["status"] == obj.status
        assert record["keypoints"]["xy"] == obj.keypoints_xy.tolist()
        assert record["keypoints"]["ids"] == obj.keypoint_ids.tolist()
        if obj.has_estimate:
            assert record["rotation_optical"] == obj.rotation_optical.tolist()
            assert record["quaternion"] == obj.quaternion.tolist()
    # the output bag carries the node's messages for each frame
    with BagReader(tmp_path / "out" / "bag") as reader:
        assert reader.topics["/starmap_node/poses"].count == len(scenes)
        assert reader.topics["/starmap_node/keypoints"].count == len(scenes)
        first = next(iter(reader.messages(["/starmap_node/poses"])))
    frame0 = pipeline.process(scenes[0].image, Boxes(scenes[0].boxes, np.ones(2), scenes[0].class_ids))
    from std_msgs.msg import Header

    want = pose_array_message(frame0, Header(), PinholeCamera.assumed(scenes[0].image.shape))
    got = [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in first.msg.poses]
    assert got == [(p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w) for p in want.poses]
    assert first.msg.header.stamp.sec * 10**9 + first.msg.header.stamp.nanosec == scenes[0].stamp_ns


def test_mcap_and_sqlite3_inputs_and_outputs_agree(setup, tmp_path):
    root, model, scenes = setup
    a = _run(write_bag(tmp_path / "a", scenes, "mcap"), tmp_path / "ra", model)
    b = _run(write_bag(tmp_path / "b", scenes, "sqlite3"), tmp_path / "rb", model, storage="sqlite3")
    assert _records(tmp_path / "ra") == _records(tmp_path / "rb")
    assert a["output"]["topics"] == b["output"]["topics"]
    with BagReader(tmp_path / "rb" / "bag") as reader:
        assert reader.storage_ids == ["sqlite3"]


def test_box_table_and_compressed_images_give_the_same_estimates(setup, tmp_path):
    root, model, scenes = setup
    base = _run(write_bag(tmp_path / "v", scenes), tmp_path / "rv", model)
    params = tmp_path / "p.yaml"
    params.write_text('starmap_node:\n  ros__parameters:\n    class_names: "box"\n')
    table = _run(write_bag(tmp_path / "t", scenes, detections="box_table", image_kind="png"), tmp_path / "rt",
                 model, params)
    assert table["inputs"]["detections_kind"] == "box_table"
    assert table["inputs"]["image_type"] == "sensor_msgs/msg/CompressedImage"
    strip = [{k: v for k, v in r.items() if k != "class_id"} for r in _records(tmp_path / "rv")]
    assert strip == [{k: v for k, v in r.items() if k != "class_id"} for r in _records(tmp_path / "rt")]
    assert base["objects"] == table["objects"]


def test_out_of_order_and_unpaired_frames_are_counted(setup, tmp_path):
    root, model, scenes = setup
    # image 3 carries the stamp of image 1 (so does its detections message)
    order = [0, 1, 2, 1, 4]
    bag = write_bag(tmp_path / "o", scenes, stamp_order=order)
    # live: the synchroniser has paired past that stamp already
    live = _run(bag, tmp_path / "ro", model, live_sync=True)["frames"]
    assert live["skipped"] == {"sync_image_stale": 1}  # the node's name for it
    assert "at or before an already paired stamp" in live["examples"]["sync_image_stale"]
    assert live["accounted"] and live["images"] == 5
    # offline (default): image 3 pairs with the first detections message of its stamp; the repeat is unused
    offline = _run(bag, tmp_path / "rf", model)["frames"]
    assert offline["processed"] == 5 and offline["skipped"] == {} and offline["accounted"]
    assert offline["gate"]["sync_detections_unmatched"] == 1
    # whole-image mode pairs nothing and processes every image
    whole = _run(write_bag(tmp_path / "w", scenes), tmp_path / "rw", model, detections_topic="none")
    assert whole["inputs"]["detections_topic"] is None and whole["frames"]["processed"] == 5
    assert whole["objects"]["total"] == 5


def _bag_with_problems(path, scenes):
    """Frames: 0 fine, 1 16-bit image, 2 empty detections, 3 no detections message, 4 fine."""
    ts = vision_msgs_typestore()
    with BagWriter(path, ts, "mcap") as writer:
        writer.add_topic(IMAGE_TOPIC, "sensor_msgs/msg/Image")
        writer.add_topic(DETECTIONS_TOPIC, "vision_msgs/msg/Detection2DArray")
        for i, scene in enumerate(scenes):
            hdr = messages.header(ts, scene.stamp_ns)
            image = messages.image(ts, scene.image, hdr)
            if i == 1:
                image = ts.types["sensor_msgs/msg/Image"](header=hdr, height=4, width=4, encoding="16UC1",
                                                          is_bigendian=0, step=8, data=np.zeros(32, np.uint8))
            writer.write(IMAGE_TOPIC, scene.stamp_ns, image)
            if i != 3:
                boxes = scene.boxes if i != 2 else np.zeros((0, 4))
                writer.write(DETECTIONS_TOPIC, scene.stamp_ns + 1,
                             messages.detection_array(ts, hdr, boxes, scene.class_ids[:len(boxes)]))
    return path


def test_bad_images_empty_and_missing_detections_are_counted(setup, tmp_path):
    root, model, scenes = setup
    summary = _run(_bag_with_problems(tmp_path / "bad", scenes), tmp_path / "r", model)
    frames = summary["frames"]
    # image 3 waits for detections until image 4 pairs: then it can never match any more
    assert frames["skipped"] == {"bad_image:encoding_16UC1": 1, "no_detections": 1, "sync_image_unmatched": 1}
    assert frames["processed"] == 2 and frames["accounted"]
    assert "16UC1" in frames["examples"]["bad_image:encoding_16UC1"]
    # as in the node, the empty frame still gets (empty) keypoints and poses
    assert summary["output"]["topics"]["/starmap_node/poses"] == 3


def _bag_with_stamps(path, scenes, stamps, without_detections=()):
    """Image i and its detections carry header stamp ``stamps[i]``; bag times run on regularly."""
    ts = vision_msgs_typestore()
    with BagWriter(path, ts, "mcap") as writer:
        writer.add_topic(IMAGE_TOPIC, "sensor_msgs/msg/Image")
        writer.add_topic(DETECTIONS_TOPIC, "vision_msgs/msg/Detection2DArray")
        for i, (scene, stamp) in enumerate(zip(scenes, stamps)):
            hdr = messages.header(ts, stamp)
            writer.write(IMAGE_TOPIC, scene.stamp_ns, messages.image(ts, scene.image, hdr))
            if i not in without_detections:
                writer.write(DETECTIONS_TOPIC, scene.stamp_ns + 1,
                             messages.detection_array(ts, hdr, scene.boxes, scene.class_ids))
    return path


def test_zero_future_and_jumping_stamps_are_gated_as_in_the_node(setup, tmp_path):
    root, model, _ = setup
    scenes = make_scenes(8, seed=4)
    stamps = [s.stamp_ns for s in scenes]
    stamps[1] += 3600 * 10**9  # an hour ahead of its bag time: a broken clock
    stamps[2] = 0  # a driver that does not stamp
    for i in (5, 6, 7):  # the publisher restarted: stamps a minute back
        stamps[i] -= 60 * 10**9
    # image 4 has no detections: it is still queued when the jump restarts the pairing (live pairing)
    bag = _bag_with_stamps(tmp_path / "in", scenes, stamps, without_detections={4})
    offline = _run(bag, tmp_path / "rf", model)["frames"]  # by stamp: no queue to restart, image 4 unmatched
    assert offline["skipped"] == {"image_future_stamp": 1, "image_zero_stamp": 1, "sync_image_unmatched": 1}
    assert offline["processed"] == 5 and offline["accounted"] and offline["gate"]["stamp_jumps"] == 0
    summary = _run(bag, tmp_path / "r", model, live_sync=True)
    frames = summary["frames"]
    assert frames["skipped"] == {"image_future_stamp": 1, "image_zero_stamp": 1, "sync_image_reset": 1}
    assert set(frames["skipped"]) <= set(IMAGE_DROP_REASONS)  # the names of the node's /diagnostics
    assert frames["processed"] == 5 and frames["accounted"]  # 0, 3 and the three after the jump
    gate = frames["gate"]
    assert (gate["detections_future_stamp"], gate["detections_zero_stamp"], gate["stamp_jumps"]) == (1, 1, 1)
    assert "header stamp is 0" in frames["examples"]["image_zero_stamp"]
    assert "ahead of the bag's receive time" in frames["examples"]["image_future_stamp"]
    assert "stamps jumped back by 59.8 s" in frames["examples"]["stamp_jump"]  # from image 3, the last paired
    assert [r["frame"] for r in _records(tmp_path / "r")][::2] == [0, 3, 5, 6, 7]


def test_images_left_waiting_at_the_end_are_counted_pending(setup, tmp_path):
    root, model, scenes = setup
    bag = _bag_with_stamps(tmp_path / "in", scenes, [s.stamp_ns for s in scenes], without_detections={4})
    frames = _run(bag, tmp_path / "r", model, live_sync=True)["frames"]
    assert frames["skipped"] == {"sync_image_pending": 1} and frames["processed"] == 4 and frames["accounted"]
    offline = _run(bag, tmp_path / "rf", model)["frames"]  # nothing waits offline: no partner in the bag
    assert offline["skipped"] == {"sync_image_unmatched": 1} and offline["processed"] == 4


def test_truncated_bag_is_a_clear_error(setup, tmp_path, capsys):
    root, model, scenes = setup
    bag = write_bag(tmp_path / "in", scenes)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:int(mcap.stat().st_size * 0.7)])
    status = cli_main(["run", str(bag), "--out", str(tmp_path / "r1"), "--model", str(model), "--quiet"])
    assert status == 2 and not (tmp_path / "r1").exists() and not (tmp_path / "r1.partial").exists()
    assert "truncated or damaged" in capsys.readouterr().err


def _damage_part_way(db) -> None:
    """Zero 1 % of a .db3 where the file still opens but reading stops part-way (which 1 % that is depends on
    the page layout of the written messages, so the first fitting place from 30 % on is taken)."""
    original = db.read_bytes()
    for start in range(30, 90, 5):
        data = bytearray(original)
        a, b = len(data) * start // 100, len(data) * (start + 1) // 100
        data[a:b] = bytes(b - a)
        db.write_bytes(bytes(data))
        try:
            with BagReader(db) as reader:
                read = sum(1 for _ in reader.messages([IMAGE_TOPIC]))
        except BagError as error:
            if "failed after" in str(error):
                return
            continue
        assert read == 12, f"zeroed bytes at {start} % gave {read} images and no error"
    raise AssertionError(f"no place in {db} that opens but fails part-way")


def test_bag_damaged_part_way_errors_or_runs_up_to_the_damage(setup, tmp_path):
    root, model, scenes = setup
    bag = write_bag(tmp_path / "in", make_scenes(12, seed=5), storage="sqlite3")
    db = next(bag.glob("*.db3"))
    _damage_part_way(db)
    assert cli_main(["run", str(db), "--out", str(tmp_path / "r1"), "--model", str(model), "--quiet"]) == 2
    assert not (tmp_path / "r1").exists()
    summary = _run(db, tmp_path / "r2", model, allow_truncated=True)
    assert "truncated or corrupt" in summary["frames"]["read_error"]
    assert 0 < summary["frames"]["images"] < 12 and summary["frames"]["accounted"]


def test_cli_errors_are_one_clear_line(setup, tmp_path, capsys):
    root, model, scenes = setup
    missing = tmp_path / "missing"
    assert cli_main(["run", str(missing), "--out", str(tmp_path / "o"), "--model", str(model)]) == 2
    assert "does not exist" in capsys.readouterr().err
    bag = write_bag(tmp_path / "in", scenes[:2], ground_truth=False)
    bad = tmp_path / "bad.yaml"
    bad.write_text("starmap_node:\n  ros__parameters:\n    peak_treshold: 0.1\n")
    assert cli_main(["run", str(bag), "--out", str(tmp_path / "o"), "--params", str(bad),
                     "--model", str(model)]) == 2
    err = capsys.readouterr().err
    assert "unknown parameter(s) ['peak_treshold']" in err and "Traceback" not in err
    with pytest.raises(ParamsError, match="outside"):
        bad.write_text("starmap_node:\n  ros__parameters:\n    peak_threshold: 3.0\n")
        _run(bag, tmp_path / "o", model, bad)
    assert cli_main(["run", str(bag), "--out", str(tmp_path / "o"), "--model", str(model), "--quiet"]) == 0
    assert cli_main(["run", str(bag), "--out", str(tmp_path / "o"), "--model", str(model)]) == 2
    assert "exists already" in capsys.readouterr().err


def test_flip_test_parameter_runs_the_mirrored_crop_too(setup, tmp_path):
    root, model, scenes = setup
    bag = write_bag(tmp_path / "in", scenes)
    params = tmp_path / "p.yaml"
    params.write_text("starmap_node:\n  ros__parameters:\n    flip_test: true\n")
    summary = _run(bag, tmp_path / "out", model, params)
    assert summary["frames"]["processed"] == len(scenes)
    flipped = StarMapPipeline(FlipTestRunner(StarMapSession(model, threads=2)))
    plain = StarMapPipeline(StarMapSession(model, threads=2))
    records = _records(tmp_path / "out")
    want, plain_rot = [], []
    for scene in scenes:
        boxes = Boxes(scene.boxes, np.ones(len(scene.boxes)), scene.class_ids)
        want += flipped.process(scene.image, boxes).objects
        plain_rot += [_rotation(obj) for obj in plain.process(scene.image, boxes).objects]
    got = [r.get("rotation_optical") for r in records]
    assert got == [_rotation(obj) for obj in want] and any(r is not None for r in got)
    assert got != plain_rot  # the mirrored pass (canview x negated) changed the orientations


def _rotation(obj):
    return obj.rotation_optical.tolist() if obj.has_estimate else None
