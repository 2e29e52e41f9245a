"""Orientation-confidence features: alignment terms, the feature vector, template agreement, depth vs PnP."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from starmap_ros.core import confidence_features as c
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


def grid_keypoints(rng, n, box, crop_scale):
    """A crop of ``box`` and n keypoints on its 16 x 16 output grid: (transform, image xy (n, 2), depth (n,),
    lifted view points (n, 3), canview (n, 3))."""
    transform = crop_transform_for_box(box, 64, crop_scale)
    rows, cols = rng.integers(0, 16, n), rng.integers(0, 16, n)
    depth = rng.normal(0, 0.1, n)
    points = lift_to_view(rows, cols, depth, (16, 16))
    xy = transform.grid_to_image(np.column_stack([cols, rows]).astype(float), 16)
    return transform, xy, depth, points, rng.uniform(-0.5, 0.5, (n, 3))


def test_object_features_from_image_keypoints_match_decoder_lift():
    rng = np.random.default_rng(4)
    transform, xy, depth, points, q = grid_keypoints(rng, 7, [40.0, 30.0, 140.0, 90.0], 1.5)
    scores = rng.uniform(0.1, 1.0, 7)
    scale, rotation, _ = g.similarity_transform(q, points, scores)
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


def test_depth_pnp_angle_is_zero_for_consistent_points_and_large_for_a_wrong_depth():
    from starmap_ros.core.geometry import rotation_from_viewpoint

    rng = np.random.default_rng(4)
    canview = rng.uniform(-0.5, 0.5, (8, 3))
    rotation = rotation_from_viewpoint(0.6, 0.4, 0.1)
    view = 0.4 * canview @ rotation.T + np.array([0.5, 0.5, 0.0])
    scores = rng.uniform(0.2, 1.0, 8)
    assert c.depth_pnp_angle(canview, view, scores) < 1e-6
    wrong = view.copy()
    wrong[:, 2] = rng.uniform(-0.2, 0.2, 8)  # a regressed depth unrelated to the 2D layout
    assert c.depth_pnp_angle(canview, wrong, scores) > np.radians(10.0)


def test_template_agreement_is_zero_on_the_template_and_measures_a_turned_one():
    rng = np.random.default_rng(6)
    q, p, w = noisy_object(rng, noise=0.0)
    scale, rotation, _ = g.similarity_transform(q, p, w)
    names = c.FEATURE_NAMES
    exact = dict(zip(names, c.confidence_features(q, p, w, [0, 0, 50, 50], rotation, 0.0, scale, q.copy())))
    assert exact["template_distance"] == pytest.approx(0.0, abs=1e-12)
    assert exact["template_angle"] == pytest.approx(0.0, abs=1e-6)
    turned = q @ g.rot_z(math.radians(20.0)).T  # a template whose points sit 20 deg round the up axis
    f = dict(zip(names, c.confidence_features(q, p, w, [0, 0, 50, 50], rotation, 0.0, scale, turned)))
    assert math.degrees(f["template_angle"]) == pytest.approx(20.0, abs=1e-6)
    expected = np.sum(w * np.linalg.norm(q - turned, axis=1)) / np.sum(w)
    assert f["template_distance"] == pytest.approx(expected)
    # no template: the two template features are NaN (the model imputes them); the others are unchanged
    none = dict(zip(names, c.confidence_features(q, p, w, [0, 0, 50, 50], rotation, 0.0, scale)))
    assert all(math.isnan(none[n]) for n in c.IMPUTED_FEATURES)
    assert all(none[n] == exact[n] for n in names if n not in c.IMPUTED_FEATURES)
    # every keypoint on one template point: no rotation fits it, the angle says so (pi)
    single = dict(zip(names, c.confidence_features(q, p, w, [0, 0, 50, 50], rotation, 0.0, scale,
                                                   np.zeros_like(q))))
    assert single["template_angle"] == pytest.approx(math.pi)


def test_spread_and_depth_range_features():
    rng = np.random.default_rng(7)
    q, p, w = noisy_object(rng)
    scale, rotation, _ = g.similarity_transform(q, p, w)
    f = dict(zip(c.FEATURE_NAMES, c.confidence_features(q, p, w, [0, 0, 50, 50], rotation, 0.0, scale)))
    wn = w / w.sum()
    assert f["canview_spread"] == pytest.approx(math.sqrt(wn @ np.sum((q - wn @ q) ** 2, axis=1)))
    assert f["depth_range"] == pytest.approx(p[:, 2].max() - p[:, 2].min())


def test_object_features_read_the_template_points_of_the_usable_keypoints():
    rng = np.random.default_rng(8)
    transform, xy, depth, points, q = grid_keypoints(rng, 6, [0.0, 0.0, 64.0, 64.0], 1.0)
    scores = np.array([0.9, 0.8, 0.0, 0.7, 0.6, 0.5])  # the third keypoint is not used
    template = q + rng.normal(0, 0.05, q.shape)
    scale, rotation, _ = g.similarity_transform(q[scores > 0], points[scores > 0], scores[scores > 0])
    obj = SimpleNamespace(keypoints_xy=xy, keypoint_scores=scores, canview=q, depth=depth, transform=transform,
                          box=np.array([0.0, 0.0, 64.0, 64.0]), rotation_view=rotation, residual=0.01, scale=scale,
                          template_points=template)
    used = scores > 0
    expected = c.confidence_features(q[used], c.view_points_from_image(xy, depth, transform)[used], scores[used],
                                     obj.box, rotation, 0.01, scale, template[used])
    np.testing.assert_allclose(c.object_confidence_features(obj), expected, rtol=1e-9, atol=1e-12)
    assert np.all(np.isfinite(expected))
