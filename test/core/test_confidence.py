"""Orientation-confidence features and the calibrated model: alignment terms, features, predict, covariance, JSON."""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from starmap_ros.core import confidence as c
from starmap_ros.core import geometry as g
from starmap_ros.core.crop import crop_transform_for_box
from starmap_ros.core.decode import lift_to_view


def random_rotation(rng):
    return g.matrix_from_quaternion(rng.normal(size=4))


def noisy_object(rng, n=8, noise=0.01):
    q = rng.uniform(-0.5, 0.5, (n, 3))
    rotation = random_rotation(rng)
    p = 0.4 * q @ rotation.T + [0.5, 0.5, 0.0] + rng.normal(0, noise, (n, 3))
    return q, p, rng.uniform(0.2, 1.0, n)


def best_scale_residual(q, p, w, rotation):
    """Weighted RMS residual of a fixed rotation with least-squares scale >= 0 and translation (lstsq)."""
    w = w / w.sum()
    rq = q @ rotation.T
    design = np.column_stack([rq.reshape(-1), np.tile(np.eye(3), (len(q), 1))])
    sw = np.repeat(np.sqrt(w), 3)
    sol = np.linalg.lstsq(design * sw[:, None], p.reshape(-1) * sw, rcond=None)[0]
    if sol[0] < 0:
        sol = np.concatenate([[0.0], w @ p])
    fitted = (design @ sol).reshape(-1, 3)
    return math.sqrt(float(w @ np.sum((p - fitted) ** 2, axis=1)))


def test_alignment_terms_agree_with_umeyama():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q, p, w = noisy_object(rng)
        scale, rotation, translation = g.similarity_transform(q, p, w)
        terms = c.alignment_terms(q, p, w)
        direct = math.sqrt(float((w / w.sum()) @ np.sum((p - (scale * q @ rotation.T + translation)) ** 2, axis=1)))
        assert terms.residual_at_trace(terms.traces[0]) == pytest.approx(direct, rel=1e-9, abs=1e-12)
        u = terms.quaternions[:, 0]
        assert g.rotation_error(g.matrix_from_quaternion([u[1], u[2], u[3], u[0]]), rotation) < 1e-6
        assert terms.residual_at_rotation(rotation) == pytest.approx(best_scale_residual(q, p, w, rotation), abs=1e-9)


def test_half_turn_residual_is_the_best_half_turn():
    rng = np.random.default_rng(2)
    q, p, w = noisy_object(rng, noise=0.03)
    _, rotation, _ = g.similarity_transform(q, p, w)
    terms = c.alignment_terms(q, p, w)
    half_turn = terms.residual_at_trace(terms.traces[1])
    axes = rng.normal(size=(3000, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    sampled = [best_scale_residual(q, p, w, rotation @ g.so3_exp(np.pi * a)) for a in axes]
    assert min(sampled) >= half_turn - 1e-9
    assert min(sampled) < half_turn + 0.01  # dense sampling comes close to the optimum


def test_features_order_and_flip_ambiguity():
    rng = np.random.default_rng(3)
    q, p, w = noisy_object(rng)
    scale, rotation, translation = g.similarity_transform(q, p, w)
    residual = c.alignment_terms(q, p, w).residual_at_trace(c.alignment_terms(q, p, w).traces[0])
    f = dict(zip(c.FEATURE_NAMES, c.confidence_features(q, p, w, [10, 20, 110, 60], rotation, residual, scale)))
    assert len(f) == len(c.FEATURE_NAMES)
    assert f["num_keypoints"] == 8 and f["box_size_px"] == 100 and f["log_box_size_px"] == pytest.approx(math.log(100))
    assert f["mean_peak_score"] == pytest.approx(np.mean(w)) and f["max_peak_score"] == pytest.approx(np.max(w))
    assert 0 <= f["half_turn_ratio"] < 0.5 and f["half_turn_gap"] > 0.05
    assert f["up_flip_gap"] >= f["half_turn_gap"] - 1e-12  # the flip is one of the half turns
    # keypoints on the up axis: the front/back flip explains them as well as the best rotation
    q_axis = np.column_stack([rng.normal(0, 1e-4, 6), rng.normal(0, 1e-4, 6), np.linspace(-0.5, 0.5, 6)])
    q_axis[0, :2] = [0.01, 0.0]  # not exactly collinear
    p_axis = 0.4 * q_axis @ rotation.T
    s2, r2, _ = g.similarity_transform(q_axis, p_axis)
    f2 = dict(zip(c.FEATURE_NAMES, c.confidence_features(q_axis, p_axis, np.ones(6), [0, 0, 50, 50], r2, 0.0, s2)))
    assert f2["up_flip_gap"] < 0.05 * f["up_flip_gap"]


def test_object_features_from_image_keypoints_match_decoder_lift():
    rng = np.random.default_rng(4)
    transform = crop_transform_for_box([40.0, 30.0, 140.0, 90.0], 64, 1.5)
    rows, cols = rng.integers(0, 16, 7), rng.integers(0, 16, 7)
    depth = rng.normal(0, 0.1, 7)
    points = lift_to_view(rows, cols, depth, (16, 16))
    q = rng.uniform(-0.5, 0.5, (7, 3))
    scores = rng.uniform(0.1, 1.0, 7)
    scale, rotation, _ = g.similarity_transform(q, points, scores)
    xy = transform.grid_to_image(np.column_stack([cols, rows]).astype(float), 16)
    obj = SimpleNamespace(keypoints_xy=xy, keypoint_scores=scores, canview=q, depth=depth, transform=transform,
                          box=np.array([40.0, 30.0, 140.0, 90.0]), rotation_view=rotation, residual=0.02, scale=scale)
    expected = c.confidence_features(q, points, scores, obj.box, rotation, 0.02, scale)
    np.testing.assert_allclose(c.object_confidence_features(obj), expected, rtol=1e-9, atol=1e-12)
    assert c.object_confidence_features(SimpleNamespace(**{**obj.__dict__, "rotation_view": None})) is None
    few = SimpleNamespace(**{**obj.__dict__, "keypoint_scores": np.array([1, 1, 0, 0, 0, 0, 0.0])})
    assert c.object_confidence_features(few) is None


def test_features_reject_bad_input():
    with pytest.raises(ValueError, match="at least|>= 3"):
        c.confidence_features(np.zeros((2, 3)), np.zeros((2, 3)), np.ones(2), [0, 0, 1, 1], np.eye(3), 0.0, 1.0)
    q, p, w = noisy_object(np.random.default_rng(5))
    with pytest.raises(ValueError, match="finite"):
        c.confidence_features(q, p, w, [0, 0, 1, np.nan], np.eye(3), 0.0, 1.0)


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


def test_depth_pnp_angle_is_zero_for_consistent_points_and_large_for_a_wrong_depth():
    from starmap_ros.core.confidence import depth_pnp_angle
    from starmap_ros.core.geometry import rotation_from_viewpoint

    rng = np.random.default_rng(4)
    canview = rng.uniform(-0.5, 0.5, (8, 3))
    rotation = rotation_from_viewpoint(0.6, 0.4, 0.1)
    view = 0.4 * canview @ rotation.T + np.array([0.5, 0.5, 0.0])
    scores = rng.uniform(0.2, 1.0, 8)
    assert depth_pnp_angle(canview, view, scores) < 1e-6
    wrong = view.copy()
    wrong[:, 2] = rng.uniform(-0.2, 0.2, 8)  # a regressed depth unrelated to the 2D layout
    assert depth_pnp_angle(canview, wrong, scores) > np.radians(10.0)
