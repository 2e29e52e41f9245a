"""Rotation metrics with the failure rule, and PCK with both identity protocols."""

import numpy as np
import pytest

from starmap_ros.core.metrics import category_mean, pck_learned, pck_oracle, pck_table, rotation_metrics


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
