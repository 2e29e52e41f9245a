"""Rendered sequences for the temporal filter: exact relative rotations, and the jitter / error figures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starmap_ros.core.geometry import rot_x, rot_z, rotation_error, view_to_optical
from training.filter_eval import figures, per_object_values
from training.sequences import SequenceConfig, SequenceFrame, render_sequence

FLIP = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def orbit():
    return render_sequence(SequenceConfig("orbit", frames=3, width=160, height=120, arc_deg=30.0, seed=1))


def test_a_still_object_turns_with_the_camera(orbit):
    assert [f.stamp_ns for f in orbit] == sorted({f.stamp_ns for f in orbit})
    first, last = orbit[0], orbit[-1]
    camera_change = FLIP @ last.camera_rotation @ first.camera_rotation.T @ FLIP  # optical frame
    assert rotation_error(camera_change, np.eye(3)) == pytest.approx(math.radians(30.0), abs=1e-6)
    common = set(first.object_indices.tolist()) & set(last.object_indices.tolist())
    assert common
    for k in common:
        r0 = first.rotations_optical[first.object_indices.tolist().index(k)]
        r1 = last.rotations_optical[last.object_indices.tolist().index(k)]
        np.testing.assert_allclose(r1 @ r0.T, camera_change, atol=1e-9)
    assert first.image.shape == (120, 160, 3) and first.image.dtype == np.uint8
    assert np.all(first.boxes[:, 2] > first.boxes[:, 0])


def test_the_turning_object_turns_about_the_world_up_axis_at_a_constant_rate():
    frames = render_sequence(SequenceConfig("turn", frames=3, width=160, height=120, turn_deg=40.0, seed=2))
    np.testing.assert_array_equal(frames[0].camera_rotation, frames[-1].camera_rotation)  # still camera
    r = [f.rotations_optical[0] for f in frames]
    up_optical = view_to_optical(frames[0].camera_rotation) @ np.array([0.0, 0.0, 1.0])
    for a, b in ((0, 1), (1, 2)):
        change = r[b] @ r[a].T
        assert rotation_error(change, np.eye(3)) == pytest.approx(math.radians(20.0), abs=1e-6)
        angle = math.acos(np.clip((np.trace(change) - 1) / 2, -1, 1))
        axis = np.array([change[2, 1] - change[1, 2], change[0, 2] - change[2, 0], change[1, 0] - change[0, 1]])
        np.testing.assert_allclose(axis / (2 * math.sin(angle)), up_optical, atol=1e-9)


def _frame(t: int, rotation) -> SequenceFrame:
    return SequenceFrame(t, np.zeros((4, 4, 3), np.uint8), np.array([[0, 0, 2, 2.0]]), ("box",), np.array([0]),
                         np.asarray(rotation)[None], np.eye(3), np.eye(3))


def test_jitter_is_the_output_change_minus_the_true_change():
    truth = [rot_z(math.radians(2.0 * t)) @ rot_x(0.3) for t in range(5)]
    frames = [_frame(t, r) for t, r in enumerate(truth)]
    exact = figures(*per_object_values(frames, [{0: r} for r in truth]))
    assert exact["med_err_deg"] == pytest.approx(0.0, abs=1e-6)
    assert exact["jitter_median_deg"] == pytest.approx(0.0, abs=1e-6)
    frozen = figures(*per_object_values(frames, [{0: truth[0]} for _ in truth]))  # output never moves
    assert frozen["jitter_median_deg"] == pytest.approx(2.0, abs=1e-6) and frozen["pairs"] == 4
    assert frozen["med_err_deg"] == pytest.approx(4.0, abs=1e-6)
    missing = figures(*per_object_values(frames, [{0: truth[0]}, {}, {0: truth[2]}, {0: truth[3]}, {0: truth[4]}]))
    assert missing["pairs"] == 2 and missing["acc_pi6"] == pytest.approx(0.8)  # no output counts as error pi


def test_filter_eval_writes_both_settings_for_every_sequence(tmp_path):
    import json

    from training.filter_eval import main

    assert main(["--out", str(tmp_path), "--kinds", "orbit", "turn", "--seeds", "3", "--frames", "4",
                 "--threads", "1"]) == 0
    report = json.loads((tmp_path / "filter.json").read_text())
    for name in ("orbit_seed3", "turn_seed3", "all_orbit", "all_turn", "all"):
        for setting in ("none", "so3"):
            figures_of = report[name][setting]
            assert figures_of["n"] > 0 and 0.0 <= figures_of["acc_pi6"] <= 1.0 and figures_of["pairs"] > 0
    assert report["all"]["none"]["n"] == report["all_orbit"]["none"]["n"] + report["all_turn"]["none"]["n"]
    for name in ("orbit_seed3", "turn_seed3"):  # the per-frame trace behind each median
        trace = report[name]["so3"]["errors_deg"]
        assert len(trace) == report[name]["so3"]["n"] and all(0.0 <= e <= 180.0 for e in trace)
        assert report[name]["so3"]["med_err_deg"] == pytest.approx(float(np.median(trace)), abs=0.01)
        assert report[name]["so3"]["mean_err_deg"] == pytest.approx(float(np.mean(trace)), abs=0.01)
    assert "mean error (deg)" in (tmp_path / "filter.md").read_text()
    assert "| all | so3 |" in (tmp_path / "filter.md").read_text()
