"""`starmap-bag eval`'s frame-to-frame jitter: in the table and the JSON, equal to ``metrics.frame_jitter`` on
the run's outputs, with objects followed across frames by detection id (else index) within a category."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from starmap_ros.bag import evaluate as ev
from starmap_ros.bag.cli import main as cli_main
from starmap_ros.bag.run import RunOptions, run_bag
from starmap_ros.core import metrics
from starmap_ros.core.geometry import matrix_from_quaternion, rot_x, rot_z
from test.bag.bag_factory import make_scenes, tiny_model, write_bag


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("jitter")
    scenes = make_scenes(4, seed=5)
    bag = write_bag(root / "bag", scenes)
    run_bag(bag, root / "run", None, RunOptions(model=str(tiny_model(root)), progress=False, threads=1))
    return root, scenes, bag


def test_eval_reports_the_jitter_of_the_run(run, capsys):
    root, scenes, bag = run
    assert cli_main(["eval", str(root / "run"), "--gt", str(bag), "--no-plots"]) == 0
    printed = capsys.readouterr().out
    result = json.loads((root / "run" / "eval" / "eval.json").read_text())
    records = [json.loads(x) for x in (root / "run" / "results.jsonl").read_text().splitlines()]
    outputs = {(r["stamp_ns"], r["detection_index"]): r["rotation_optical"] for r in records}
    truth = [{i: matrix_from_quaternion(q) for i, q in enumerate(s.quaternions)} for s in scenes]
    found = [
        {
            i: None if outputs[(s.stamp_ns, i)] is None else np.array(outputs[(s.stamp_ns, i)])
            for i in range(len(s.quaternions))
        }
        for s in scenes
    ]
    want = metrics.jitter_summary(metrics.frame_jitter(truth, found))
    assert want["jitter_pairs"] > 0  # the tiny model gives orientations on these blobs
    for block in (result["all"], result["categories"]["box"]):
        assert block["jitter_pairs"] == want["jitter_pairs"] <= 3 * 2
        assert block["jitter_median_deg"] == pytest.approx(want["jitter_median_deg"], abs=1e-9)
        assert block["jitter_mean_deg"] == pytest.approx(want["jitter_mean_deg"], abs=1e-9)
    header = next(line for line in printed.splitlines() if line.startswith("| category |"))
    column = header.split(" | ").index("jitter median (deg)")
    row = next(line for line in printed.splitlines() if line.startswith("| **all** |"))
    assert row.split(" | ")[column] == f"{want['jitter_median_deg']:.2f}"
    assert "jitter median (deg)" in (root / "run" / "eval" / "eval.md").read_text()


def _object(stamp, index, rotation, category="car", detection_id=""):
    gt = ev.GroundTruthObject(stamp, index, category, rotation, np.zeros((0, 2)), np.zeros(0, bool), None, detection_id)
    pred = ev.PredictedObject(
        stamp,
        index,
        category,
        rotation,
        np.zeros((0, 2)),
        np.zeros(0, np.int64),
        np.zeros(0),
        np.array([0.0, 0.0, 10.0, 10.0]),
    )
    return gt, pred


def test_objects_are_followed_by_id_and_category_not_by_list_position():
    turning = [rot_z(math.radians(5.0 * t)) @ rot_x(0.5) for t in range(3)]  # 5 deg per frame
    still = rot_x(-0.4)
    ground_truth, predictions = {}, {}
    for t in range(3):
        stamp = 100 + t
        order = [("a", turning[t]), ("b", still)] if t % 2 == 0 else [("b", still), ("a", turning[t])]
        for index, (name, rotation) in enumerate(order):  # the detector lists them in a changing order
            gt, pred = _object(stamp, index, rotation, detection_id=name)
            ground_truth[(stamp, index)], predictions[(stamp, index)] = gt, pred
    # the outputs equal the truth: followed by id, no jitter (by index alone the pairs would mix the two)
    blocks = ev.evaluate(predictions, ground_truth)
    assert blocks["all"]["jitter_pairs"] == 4 and blocks["all"]["jitter_median_deg"] == pytest.approx(0, abs=1e-6)
    # without ids but in distinct categories, the index alone never pairs two different objects
    by_category = {}
    for key, gt in ground_truth.items():
        by_category[key] = ev.GroundTruthObject(
            gt.stamp_ns, gt.detection_index, gt.detection_id, gt.rotation, gt.keypoints_xy, gt.visible, gt.box
        )
    jitter = ev.jitter_by_category(predictions, by_category)
    assert sorted(jitter) == ["a", "b"] and all(v.size == 0 for v in jitter.values())


def test_up_axis_error_ignores_a_turn_about_the_objects_own_up_axis():
    """A bottle turned by its symmetry (a half turn about its canonical z) is 180 deg off in the plain error but
    0 in the up-axis (tilt) error; a tilt of 20 deg shows in both."""
    truth = rot_x(0.5)
    ground_truth, predictions = {}, {}
    for index, predicted in enumerate([truth @ rot_z(math.pi), truth @ rot_x(math.radians(20.0))]):
        gt, _ = _object(100, index, truth, category="bottle")
        _, pred = _object(100, index, predicted, category="bottle")
        ground_truth[(100, index)], predictions[(100, index)] = gt, pred
    block = ev.evaluate(predictions, ground_truth)["categories"]["bottle"]
    assert block["up_med_err_deg"] == pytest.approx(10.0, abs=1e-6)  # median of 0 and 20 deg
    assert block["med_err_deg"] == pytest.approx(100.0, abs=1e-6)  # median of 180 and 20 deg
    del predictions[(100, 1)]  # a missing estimate counts as pi, as in MedErr
    assert ev.evaluate(predictions, ground_truth)["all"]["up_med_err_deg"] == pytest.approx(90.0, abs=1e-6)
