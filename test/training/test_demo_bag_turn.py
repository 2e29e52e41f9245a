"""The demo bag's turn motion: a still camera, the first object turning about the world up axis by --turn-deg
over the bag, the others still; the same frames as ``training.sequences``' turn sequence."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starmap_ros.bag.reader import BagReader
from starmap_ros.core.geometry import matrix_from_quaternion, rotation_error
from starmap_ros.ros.detection_messages import boxes_from_detection2d_array
from training.demo_bag import TOPICS, DemoConfig, camera_pose, main, write_demo_bag
from training.sequences import SequenceConfig, render_sequence

TURN = DemoConfig(seconds=0.6, rate=5.0, width=128, height=96, objects=2, seed=6, motion="turn", turn_deg=40.0)


def _messages(bag) -> dict[str, list]:
    with BagReader(bag) as reader:
        out: dict[str, list] = {}
        for m in reader.messages(list(reader.topics)):
            out.setdefault(m.topic, []).append(m.msg)
        return out


def _poses_by_category(msgs) -> list[dict[str, np.ndarray]]:
    """Per frame: {category: ground-truth rotation (3, 3), optical frame} (the demo's categories are distinct)."""
    frames = []
    for det, poses in zip(msgs[TOPICS["detections"]], msgs[TOPICS["gt_poses"]]):
        names = boxes_from_detection2d_array(det).class_ids
        quats = [[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w] for p in poses.poses]
        frames.append({n: matrix_from_quaternion(q) for n, q in zip(names, quats)})
    return frames


@pytest.fixture(scope="module")
def turn_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("turn") / "bag"
    info = write_demo_bag(out, "mcap", TURN, progress=False)
    return out, info


def test_the_first_object_turns_by_the_configured_angle_and_the_camera_stays_still(turn_bag):
    bag, info = turn_bag
    msgs = _messages(bag)
    assert info["frames"] == 3 and info["motion"] == "turn"
    turning, still = info["categories"]
    frames = _poses_by_category(msgs)
    assert all(turning in f for f in frames)
    first, last = frames[0][turning], frames[-1][turning]
    assert rotation_error(last, first) == pytest.approx(math.radians(40.0), abs=1e-5)
    for a, b in zip(frames, frames[1:]):  # evenly: half the turn per step
        assert rotation_error(b[turning], a[turning]) == pytest.approx(math.radians(20.0), abs=1e-5)
    # the turn is about the world up axis, which a still camera sees as one fixed optical-frame axis
    change = last @ first.T
    axis = np.array([change[2, 1] - change[1, 2], change[0, 2] - change[2, 0], change[1, 0] - change[0, 1]])
    rotation_wv, _ = camera_pose(TURN, 0, 0.0)  # world z in the view frame depends on the height, not the azimuth
    up_optical = np.diag([1.0, -1.0, -1.0]) @ rotation_wv @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(axis / np.linalg.norm(axis), up_optical, atol=1e-5)
    # still camera: the same intrinsics, and the still object keeps its orientation in the camera frame
    infos = msgs[TOPICS["camera_info"]]
    assert all(np.array_equal(i.k, infos[0].k) for i in infos)
    seen = [f[still] for f in frames if still in f]
    assert len(seen) >= 2 and all(rotation_error(r, seen[0]) < 1e-5 for r in seen)
    for index in range(3):
        np.testing.assert_array_equal(camera_pose(TURN, index, 0.3)[1], camera_pose(TURN, 0, 0.3)[1])


def test_a_one_object_turn_bag_holds_the_turn_sequence(tmp_path):
    config = DemoConfig(**{**TURN.__dict__, "objects": 1})
    info = write_demo_bag(tmp_path / "bag", "mcap", config, progress=False)
    sequence = render_sequence(SequenceConfig("turn", frames=3, rate=5.0, width=128, height=96, seed=6, turn_deg=40.0))
    msgs = _messages(tmp_path / "bag")
    category = info["categories"][0]
    for frame, image, truth in zip(sequence, msgs[TOPICS["image"]], _poses_by_category(msgs)):
        assert frame.categories == (category,)
        assert rotation_error(truth[category], frame.rotations_optical[0]) < 1e-5
        np.testing.assert_array_equal(np.frombuffer(image.data, np.uint8).reshape(frame.image.shape), frame.image)


def test_the_cli_rejects_an_unknown_motion(tmp_path):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "x"), "--motion", "spin", "--quiet"])
    with pytest.raises(ValueError, match="--motion"):
        DemoConfig(motion="spin")
