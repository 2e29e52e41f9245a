"""The calibrated orientation-confidence model: predict, imputation, covariance, JSON, validation."""

import json
import math

import numpy as np
import pytest

from starmap_ros.core import confidence as c


def make_model(**changes):
    rng = np.random.default_rng(6)
    a = rng.normal(size=(3, 3, 3))
    f = len(c.FEATURE_NAMES)
    base = dict(feature_names=c.FEATURE_NAMES, mean=np.zeros(f), std=np.ones(f), weights=np.eye(f)[0], bias=0.0,
                covariance_confidence=[0.1, 0.5, 0.9], covariance_matrices=np.einsum("bij,bkj->bik", a, a) * 0.01)
    return c.ConfidenceModel(**{**base, **changes})


def test_predict_logistic_and_isotonic():
    model = make_model()
    x = np.zeros(len(c.FEATURE_NAMES))
    x[0] = math.log(3.0)  # sigmoid(ln 3) = 3 / 4
    assert model.predict(x) == pytest.approx(0.75)
    assert make_model(bias=-math.log(3.0)).predict(x) == pytest.approx(0.5)
    assert make_model(std=np.full(len(x), 2.0)).predict(2 * x) == pytest.approx(0.75)
    flat = make_model(isotonic_x=[0.0, 1.0], isotonic_y=[0.3, 0.3])
    np.testing.assert_allclose(flat.predict(np.stack([x, -x, 5 * x])), 0.3)
    nan_row = x.copy()
    nan_row[1] = np.nan
    assert math.isnan(model.predict(nan_row))
    with pytest.raises(ValueError, match="features"):
        model.predict(np.zeros(3))


def test_missing_template_features_read_as_the_fit_mean():
    f = len(c.FEATURE_NAMES)
    weights = np.zeros(f)
    for name in c.IMPUTED_FEATURES:
        weights[c.FEATURE_NAMES.index(name)] = -2.0
    mean = np.full(f, 0.5)
    model = make_model(mean=mean, weights=weights)
    x = np.full(f, 0.5)
    for name in c.IMPUTED_FEATURES:
        x[c.FEATURE_NAMES.index(name)] = np.nan
    assert model.predict(x) == pytest.approx(0.5)  # at the mean: logit 0, whatever the weights
    far = x.copy()
    far[c.FEATURE_NAMES.index("template_angle")] = 3.0
    assert model.predict(far) < 0.01  # a present value still counts
    batch = model.impute(np.stack([x, far]))
    assert batch[0, c.FEATURE_NAMES.index("template_angle")] == 0.5 and not np.isnan(batch).any()
    assert np.isnan(x).sum() == len(c.IMPUTED_FEATURES)  # the caller's array is not changed


def test_covariance_is_symmetric_psd_for_random_inputs():
    rng = np.random.default_rng(7)
    for _ in range(50):
        a = rng.normal(size=(4, 3, 3))
        matrices = np.einsum("bij,bkj->bik", a, a) * rng.uniform(0, 1)
        matrices[rng.integers(4)] = np.zeros((3, 3))
        model = make_model(covariance_confidence=np.sort(rng.uniform(0, 1, 4)) + np.arange(4) * 1e-3,
                           covariance_matrices=matrices)
        for p in [*rng.uniform(-0.5, 1.5, 10), float("nan")]:
            cov = model.rotation_covariance(p)
            np.testing.assert_array_equal(cov, cov.T)
            assert np.linalg.eigvalsh(cov)[0] >= -1e-12
    model = make_model()
    np.testing.assert_allclose(model.rotation_covariance(0.5), model.covariance_matrices[1], atol=1e-12)
    np.testing.assert_allclose(model.rotation_covariance(0.3),
                               0.5 * (model.covariance_matrices[0] + model.covariance_matrices[1]), atol=1e-12)


def test_json_round_trip(tmp_path):
    model = make_model(isotonic_x=[0.1, 0.4, 0.9], isotonic_y=[0.05, 0.5, 0.95], bias=0.3,
                       info={"n_train": 10})
    text = json.dumps(model.to_json())
    back = c.ConfidenceModel.from_json(json.loads(text))
    assert back == model and back.info == {"n_train": 10}
    x = np.random.default_rng(8).normal(size=(5, len(c.FEATURE_NAMES)))
    np.testing.assert_array_equal(back.predict(x), model.predict(x))
    model.save(tmp_path / "m.json")
    assert c.ConfidenceModel.load(tmp_path / "m.json") == model


def test_json_with_other_features_or_version_fails_clearly():
    obj = make_model().to_json()
    other = {**obj, "feature_names": list(reversed(obj["feature_names"]))}
    with pytest.raises(ValueError, match="do not match this code's features"):
        c.ConfidenceModel.from_json(other)
    with pytest.raises(ValueError, match="version"):
        c.ConfidenceModel.from_json({**obj, "version": 99})
    with pytest.raises(ValueError, match="not a confidence model"):
        c.ConfidenceModel.from_json({"feature_names": []})
    with pytest.raises(ValueError, match="missing or mistypes"):
        c.ConfidenceModel.from_json({k: v for k, v in obj.items() if k != "logistic"})


def test_model_validation():
    with pytest.raises(ValueError, match="positive semi-definite"):
        make_model(covariance_matrices=np.stack([-np.eye(3)] * 3))
    with pytest.raises(ValueError, match="one per feature"):
        make_model(weights=np.ones(2))
    with pytest.raises(ValueError, match="increasing"):
        make_model(covariance_confidence=[0.5, 0.5, 0.9])
    with pytest.raises(ValueError, match="isotonic"):
        make_model(isotonic_x=[0.0, 1.0], isotonic_y=[0.9, 0.1])
