"""Confidence metrics: ECE and its noise floor, AUROC, accuracy at coverage, per-category calibration."""

import math

import numpy as np
import pytest

from training import confidence_metrics as metrics


def test_ece_of_calibrated_and_miscalibrated_predictors():
    np.testing.assert_allclose(metrics.expected_calibration_error([0.2, 0.2, 0.8, 0.8], [0, 0, 1, 1], bins=2), 0.2)
    rng = np.random.default_rng(4)
    p = rng.uniform(size=50000)
    y = rng.uniform(size=50000) < p
    assert metrics.expected_calibration_error(p, y) < 0.015
    assert metrics.expected_calibration_error(p**4, y) > 0.2
    assert metrics.expected_calibration_error(np.full(50000, 0.9), y) == pytest.approx(0.4, abs=0.01)


def test_ece_noise_floor_is_the_ece_a_calibrated_predictor_shows_on_few_objects():
    rng = np.random.default_rng(5)
    p = rng.uniform(0.1, 0.9, size=400)
    floor = metrics.ece_noise_floor(p, draws=400, seed=1)
    observed = [metrics.expected_calibration_error(p, rng.uniform(size=400) < p) for _ in range(400)]
    assert floor == pytest.approx(float(np.mean(observed)), rel=0.1)  # the floor is the calibrated ECE's mean
    assert 0.03 < floor < 0.08  # 400 objects in 10 bins: about sqrt(p (1 - p) / 40) per bin
    assert metrics.ece_noise_floor(np.repeat(p, 100), draws=50) < floor / 5  # shrinks with sqrt(N)
    assert metrics.ece_noise_floor(np.r_[np.zeros(50), np.ones(50)]) == 0.0  # certain labels: no noise
    with pytest.raises(ValueError, match="in \\[0, 1\\]"):
        metrics.ece_noise_floor([0.5, 1.5])


def test_auroc_known_cases():
    assert metrics.auroc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert metrics.auroc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    assert metrics.auroc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == pytest.approx(0.75)  # 3 of 4 pairs ordered
    assert metrics.auroc([0.5, 0.5, 0.5], [0, 1, 1]) == 0.5
    assert math.isnan(metrics.auroc([0.1, 0.2], [1, 1]))
    np.testing.assert_allclose(metrics.average_ranks([3.0, 1.0, 3.0, 2.0]), [3.5, 1.0, 3.5, 2.0])


def test_accuracy_at_coverage():
    conf = [0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.0]
    errors = np.radians([5, 10, 50, 5, 60, 5, 70, 80, 90, 100])
    np.testing.assert_allclose(metrics.accuracy_at_coverage(conf, errors, (0.2, 0.5, 1.0)), [1.0, 0.6, 0.4])
    with pytest.raises(ValueError, match="coverages"):
        metrics.accuracy_at_coverage(conf, errors, (0.0,))


def test_category_calibration_shows_which_category_is_over_confident():
    # one category with confidence 0.8 and half right, one with 0.2 and half right: the set's mean matches the
    # rate (0.5 against 0.5), the breakdown shows both miscalibrations
    confidence = np.array([0.8] * 4 + [0.2] * 4)
    errors = np.radians([10, 10, 50, 50, 10, 10, 50, 50])
    out = metrics.category_calibration(confidence, errors, np.array(["boat"] * 4 + ["bed"] * 4))
    assert out == {"bed": {"n": 4, "mean_confidence": pytest.approx(0.2), "positive_rate": 0.5},
                   "boat": {"n": 4, "mean_confidence": pytest.approx(0.8), "positive_rate": 0.5}}
