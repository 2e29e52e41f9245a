"""Object tracker: box IoU, matching by id and by overlap, timeouts, per-track filtered orientations."""

import numpy as np
import pytest

from starmap_ros.core import geometry as g
from starmap_ros.core.so3_filter import FilterConfig
from starmap_ros.core.tracking import ObjectTracker, box_iou

MS = 1_000_000


def test_box_iou_hand_cases():
    iou = box_iou([[0, 0, 10, 10]], [[0, 0, 10, 10], [5, 0, 15, 10], [20, 20, 30, 30], [0, 0, 5, 5]])
    np.testing.assert_allclose(iou, [[1.0, 50 / 150, 0.0, 25 / 100]])
    assert box_iou(np.zeros((0, 4)), [[0, 0, 1, 1]]).shape == (0, 1)
    assert box_iou([[0, 0, 0, 0]], [[0, 0, 0, 0]])[0, 0] == 0.0  # empty boxes: no overlap, no division by zero


def test_keeps_tracks_apart_by_id():
    rng = np.random.default_rng(0)
    rot_a, rot_b = g.rot_x(0.3), g.rot_z(1.2) @ g.rot_x(-0.4)
    # no gating: tracks that swapped objects would blend the two orientations and fail the checks below
    tracker = ObjectTracker(FilterConfig(gain=0.3, gate_angle=np.pi))
    box = [100, 100, 200, 200]
    first = None
    for k in range(30):
        order = [0, 1] if k % 2 else [1, 0]  # the detector lists them in changing order, same box
        rots = [rot_a @ g.so3_exp(rng.normal(0, 0.02, 3)), rot_b @ g.so3_exp(rng.normal(0, 0.02, 3))]
        ids = ["a", "b"]
        out = tracker.update(k * 100 * MS, [box, box], [rots[i] for i in order], detection_ids=[ids[i] for i in order])
        by_id = {ids[i]: o for i, o in zip(order, out)}
        if first is None:
            first = {name: o.track_id for name, o in by_id.items()}
        assert {name: o.track_id for name, o in by_id.items()} == first
        assert g.rotation_error(by_id["a"].rotation, rot_a) < 0.1
        assert g.rotation_error(by_id["b"].rotation, rot_b) < 0.1
    assert len(tracker.tracks) == 2


def test_drops_a_track_after_the_timeout():
    tracker = ObjectTracker(FilterConfig(track_timeout=0.5))
    t0 = tracker.update(0, [[0, 0, 10, 10]], [np.eye(3)], detection_ids=["x"])[0]
    assert t0.new_track
    same = tracker.update(400 * MS, [[0, 0, 10, 10]], [g.rot_x(0.1)], detection_ids=["x"])[0]
    assert same.track_id == t0.track_id and not same.new_track
    assert g.rotation_error(same.rotation, np.eye(3)) < 0.1  # filtered, not the raw 0.1
    tracker.update(800 * MS, [[50, 50, 60, 60]], [np.eye(3)], detection_ids=["y"])  # x not seen: still kept
    assert len(tracker.tracks) == 2
    later = tracker.update(1000 * MS, [[0, 0, 10, 10]], [g.rot_x(0.1)], detection_ids=["x"])[0]
    assert later.new_track and later.track_id != t0.track_id  # 600 ms without x > 500 ms
    np.testing.assert_allclose(later.rotation, g.rot_x(0.1), atol=1e-12)  # a fresh filter takes it as is
    tracker.update(2000 * MS, [], [])
    assert tracker.tracks == {}


def test_iou_matching_without_ids():
    tracker = ObjectTracker(FilterConfig(min_iou=0.3))
    left, right = np.array([0.0, 0, 100, 100]), np.array([300.0, 0, 400, 100])
    first = tracker.update(0, [left, right], [g.rot_x(0.2), g.rot_z(0.9)])
    shift = np.array([8.0, 4, 8, 4])
    second = tracker.update(100 * MS, [right + shift, left + shift], [g.rot_z(0.9), g.rot_x(0.2)])
    assert second[0].track_id == first[1].track_id and second[1].track_id == first[0].track_id
    assert not any(o.new_track for o in second)
    np.testing.assert_allclose(second[0].rotation, g.rot_z(0.9), atol=1e-12)
    far = tracker.update(200 * MS, [left + 60], [np.eye(3)])[0]  # IoU with the last left box < 0.3
    assert far.new_track


def test_class_and_time_rules():
    tracker = ObjectTracker()
    box = [[0, 0, 10, 10]]
    a = tracker.update(0, box, [np.eye(3)], class_ids=["chair"])[0]
    b = tracker.update(10 * MS, box, [np.eye(3)], class_ids=["car"])[0]
    assert b.new_track and b.track_id != a.track_id  # same box, other class: another object
    none = tracker.update(20 * MS, box, [None], class_ids=["car"])[0]
    assert none.track_id == b.track_id and none.rotation is None
    assert tracker.tracks[b.track_id].filter.rotation is not None
    replay = tracker.update(0, box, [np.eye(3)], class_ids=["car"])[0]
    assert replay.new_track and len(tracker.tracks) == 1  # time went backwards: all tracks cleared


def test_repeated_id_in_one_frame_gets_two_tracks():
    tracker = ObjectTracker()
    out = tracker.update(0, [[0, 0, 10, 10], [50, 50, 60, 60]], [np.eye(3), g.rot_x(0.5)], detection_ids=["d", "d"])
    assert out[0].track_id != out[1].track_id
    np.testing.assert_allclose(out[1].rotation, g.rot_x(0.5), atol=1e-12)


def test_update_checks_its_input():
    tracker = ObjectTracker()
    with pytest.raises(ValueError, match="rotations"):
        tracker.update(0, [[0, 0, 1, 1]], [])
    with pytest.raises(ValueError, match="detection_ids"):
        tracker.update(0, [[0, 0, 1, 1]], [np.eye(3)], detection_ids=["a", "b"])
    with pytest.raises(ValueError, match="finite"):
        tracker.update(0, [[0, 0, np.nan, 1]], [np.eye(3)])
