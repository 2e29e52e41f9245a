"""Rotation metrics with the failure rule, PCK with both identity protocols, and the frame-to-frame jitter."""

import math

import numpy as np
import pytest

from starmap_ros.core.geometry import rot_x, rot_z
from starmap_ros.core.metrics import (
    category_mean,
    frame_jitter,
    jitter_summary,
    pck_learned,
    pck_oracle,
    pck_table,
    rotation_metrics,
)


def test_rotation_metrics_with_failures():
    errors = np.radians([5.0, 10.0, 20.0, 40.0, np.nan])
    m = rotation_metrics(errors)
    assert m["n"] == 5 and m["n_failed"] == 1
    assert m["med_err_deg"] == pytest.approx(20.0)  # failure counts as 180 degrees
    assert m["acc_pi6"] == pytest.approx(3 / 5) and m["acc_pi18"] == pytest.approx(2 / 5)
    assert m["med_err_deg_paper"] == pytest.approx(15.0)
    assert m["acc_pi6_paper"] == pytest.approx(3 / 4)


def test_bounds_are_inclusive():
    m = rotation_metrics([np.pi / 6, np.pi / 18])
    assert m["acc_pi6"] == 1.0 and m["acc_pi18"] == 0.5


def test_empty_errors():
    m = rotation_metrics([])
    assert m["n"] == 0 and np.isnan(m["med_err_deg"])


def test_pck_learned_uses_best_scoring_prediction_of_each_id():
    gt = np.array([[10.0, 10.0], [50.0, 50.0], [90.0, 90.0]])
    visible = [True, True, False]
    pred = np.array([[11.0, 10.0], [80.0, 80.0], [50.0, 52.0], [10.0, 10.0]])
    ids = [0, 1, 1, 2]
    scores = [0.9, 0.9, 0.5, 0.9]
    # id 1's best-scoring prediction is the wrong one at (80, 80); id 2 is not visible.
    assert pck_learned(pred, ids, scores, gt, visible, box_size=(100, 100), alpha=0.1) == (1, 2)


def test_pck_oracle_uses_nearest_prediction():
    gt = np.array([[10.0, 10.0], [50.0, 50.0]])
    pred = np.array([[80.0, 80.0], [50.0, 55.0]])
    assert pck_oracle(pred, gt, [True, True], box_size=(100, 60)) == (1, 2)
    assert pck_oracle(np.zeros((0, 2)), gt, [True, True], box_size=100) == (0, 2)


def test_pck_threshold_is_strict_and_bad_box():
    assert pck_oracle([[10.0, 0.0]], [[0.0, 0.0]], [True], box_size=100) == (0, 1)
    with pytest.raises(ValueError, match="box size"):
        pck_oracle([[0, 0]], [[0, 0]], [True], box_size=0)


def test_pck_table_mean():
    t = pck_table({"car": (3, 4), "chair": (1, 2), "empty": (0, 0)})
    assert t["car"] == 0.75 and np.isnan(t["empty"]) and t["mean"] == pytest.approx(0.625)


def test_category_mean_is_unweighted_and_skips_missing_figures():
    per_category = {
        "car": {"acc_pi6": 0.5, "med_err_deg": 10.0, "n": 100},
        "chair": {"acc_pi6": 1.0, "med_err_deg": float("nan"), "n": 1},
        "sofa": {"acc_pi6": 0.0, "med_err_deg": 30.0, "n": 3},
    }
    mean = category_mean(per_category, ("acc_pi6", "med_err_deg"))
    # (0.5 + 1.0 + 0.0) / 3 regardless of the object counts; chair has no MedErr: (10 + 30) / 2.
    assert mean == {"acc_pi6": pytest.approx(0.5), "med_err_deg": pytest.approx(20.0)}


def test_category_mean_without_any_finite_value_is_nan():
    mean = category_mean({"car": {"pck": None}, "bus": {"pck": float("inf")}}, ("pck",))
    assert np.isnan(mean["pck"])
    assert np.isnan(category_mean({}, ("pck",))["pck"])


def _turning(frames: int, step_deg: float) -> list[dict]:
    """Two objects: "a" turns by step_deg per frame about z, "b" stands still (tilted)."""
    return [{"a": rot_z(math.radians(step_deg * t)) @ rot_x(0.4), "b": rot_x(-0.7)} for t in range(frames)]


def test_jitter_is_zero_for_exact_outputs_and_for_a_steady_bias():
    truth = _turning(6, 3.0)
    assert np.allclose(frame_jitter(truth, truth), 0.0, atol=1e-7) and frame_jitter(truth, truth).size == 10
    # a constant error (the same offset every frame) does not move the output between frames: no jitter
    bias = rot_x(0.3) @ rot_z(0.5)
    biased = [{k: r @ bias for k, r in frame.items()} for frame in truth]
    assert np.allclose(frame_jitter(truth, biased), 0.0, atol=1e-7)


def test_jitter_measures_the_output_change_the_truth_does_not_explain():
    truth = _turning(5, 2.0)
    # outputs alternate +-1.5 deg about z around the truth of "b" (which stands still): 3 deg per pair
    wobble = [{"b": rot_z(math.radians(1.5 if t % 2 else -1.5)) @ frame["b"]} for t, frame in enumerate(truth)]
    np.testing.assert_allclose(np.degrees(frame_jitter(truth, wobble)), 3.0, atol=1e-6)
    # a frozen output of the turning object misses the true change of 2 deg in every pair
    frozen = [{"a": truth[0]["a"]} for _ in truth]
    summary = jitter_summary(frame_jitter(truth, frozen))
    assert summary["jitter_median_deg"] == pytest.approx(2.0, abs=1e-6) and summary["jitter_pairs"] == 4
    assert summary["jitter_mean_deg"] == pytest.approx(2.0, abs=1e-6)


def test_jitter_pairs_need_truth_and_an_output_in_both_frames():
    truth = _turning(4, 1.0)
    outputs = [dict(frame) for frame in truth]
    outputs[1]["a"] = None  # no estimate: the pairs (0, 1) and (1, 2) of "a" drop out
    del truth[3]["b"]  # no ground truth: the pair (2, 3) of "b" drops out
    assert frame_jitter(truth, outputs).size == 6 - 2 - 1
    with pytest.raises(ValueError, match="frames"):
        frame_jitter(truth, outputs[:3])
    empty = jitter_summary([])
    assert empty["jitter_pairs"] == 0 and math.isnan(empty["jitter_median_deg"])
