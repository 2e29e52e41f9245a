"""The depth solver's refinement (core.depth_refine): exact without noise, the closed-form fit at depth_weight 1,
better rotations when depth is the noisy axis, the trust region, and clear errors for bad settings."""

from __future__ import annotations

import numpy as np
import pytest

from starmap_ros.core.decode import Keypoints
from starmap_ros.core.depth_refine import (
    check_refine_settings,
    exp_so3_batch,
    refine_similarity,
    rotation_angles,
)
from starmap_ros.core.geometry import rotation_error, similarity_transform, so3_exp
from starmap_ros.core.viewpoint import solve_viewpoint, solve_viewpoints
from starmap_ros.runtime.pipeline import DecodeConfig


def random_rotation(rng) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def scene(rng, n_objects: int, n_points: int = 8, uv_noise: float = 0.0, depth_noise: float = 0.0):
    """Objects (canonical points in the unit box) seen at random rotations, scale 0.6, crop-side units."""
    canview, points, weights, truths = [], [], [], []
    for _ in range(n_objects):
        q = rng.uniform(-0.5, 0.5, size=(n_points, 3))
        rotation = random_rotation(rng)
        p = 0.6 * q @ rotation.T + rng.uniform(-0.1, 0.1, size=3)
        p[:, :2] += rng.normal(scale=uv_noise, size=(n_points, 2))
        p[:, 2] += rng.normal(scale=depth_noise, size=n_points)
        canview.append(q)
        points.append(p)
        weights.append(rng.uniform(0.3, 1.0, size=n_points))
        truths.append(rotation)
    return canview, points, weights, truths


def closed_form(canview, points, weights):
    fits = [similarity_transform(q, p, w) for q, p, w in zip(canview, points, weights)]
    return np.array([f[1] for f in fits]), np.array([f[0] for f in fits])


def refine(canview, points, weights, depth_weight, max_deg):
    rotation, scale = closed_form(canview, points, weights)
    return refine_similarity(np.concatenate(canview), np.concatenate(points), np.concatenate(weights),
                             np.array([len(w) for w in weights]), rotation, scale, depth_weight, max_deg)


def test_noise_free_objects_are_recovered_exactly():
    canview, points, weights, truths = scene(np.random.default_rng(0), 5)
    rotation, scale, translation, refined = refine(canview, points, weights, 0.3, 180.0)
    assert refined.all()
    for m, truth in enumerate(truths):
        assert rotation_error(rotation[m], truth) < 1e-9
        assert scale[m] == pytest.approx(0.6, abs=1e-9)
        np.testing.assert_allclose(scale[m] * canview[m] @ rotation[m].T + translation[m], points[m], atol=1e-9)


def weighted_cost(q, p, w, rotation, scale, depth_weight):
    """The refinement's objective for one object, point by point (translation at its optimum)."""
    w = w / w.sum()
    fitted = scale * q @ rotation.T
    residual = (p - w @ p) - (fitted - w @ fitted)
    return float(w @ (residual**2 @ np.array([1.0, 1.0, depth_weight])))


def test_the_refined_fit_is_a_minimum_of_the_weighted_objective():
    rng = np.random.default_rng(6)
    canview, points, weights, _ = scene(rng, 20, uv_noise=0.01, depth_noise=0.06)
    plain, plain_scale = closed_form(canview, points, weights)
    rotation, scale, _, _ = refine(canview, points, weights, 0.3, 180.0)
    for m in range(20):
        best = weighted_cost(canview[m], points[m], weights[m], rotation[m], scale[m], 0.3)
        assert best < weighted_cost(canview[m], points[m], weights[m], plain[m], plain_scale[m], 0.3)
        for _ in range(10):  # no small move of rotation or scale lowers it
            moved = so3_exp(rng.normal(scale=1e-3, size=3)) @ rotation[m]
            nudged = scale[m] * (1 + rng.normal(scale=1e-3))
            assert weighted_cost(canview[m], points[m], weights[m], moved, nudged, 0.3) >= best - 1e-15


def test_weight_one_is_the_closed_form_fit():
    canview, points, weights, _ = scene(np.random.default_rng(1), 4, uv_noise=0.01, depth_noise=0.05)
    expected, expected_scale = closed_form(canview, points, weights)
    rotation, scale, _, refined = refine(canview, points, weights, 1.0, 30.0)
    assert not refined.any()
    np.testing.assert_allclose(rotation, expected)
    np.testing.assert_allclose(scale, expected_scale)


def test_down_weighted_depth_gives_better_rotations_when_depth_is_the_noisy_axis():
    # the trained network's situation: peak positions within a cell, depth several times worse
    canview, points, weights, truths = scene(np.random.default_rng(2), 300, uv_noise=0.01, depth_noise=0.06)
    plain, _ = closed_form(canview, points, weights)
    rotation, _, _, _ = refine(canview, points, weights, 0.3, 180.0)
    plain_err = np.degrees([rotation_error(r, t) for r, t in zip(plain, truths)])
    refined_err = np.degrees([rotation_error(r, t) for r, t in zip(rotation, truths)])
    assert np.median(refined_err) < 0.8 * np.median(plain_err)


def test_trust_region_keeps_the_closed_form_rotation_beyond_the_limit():
    canview, points, weights, _ = scene(np.random.default_rng(3), 200, uv_noise=0.01, depth_noise=0.1)
    plain, plain_scale = closed_form(canview, points, weights)
    rotation, scale, _, refined = refine(canview, points, weights, 0.3, 2.0)
    moved = np.degrees(rotation_angles(rotation, plain))
    assert 0 < refined.sum() < len(refined)  # some inside the 2 degrees, some kept
    assert moved.max() <= 2.0 + 1e-9
    np.testing.assert_allclose(rotation[~refined], plain[~refined])
    np.testing.assert_allclose(scale[~refined], plain_scale[~refined])


def test_solvers_use_the_refinement_alike_for_one_and_many_objects():
    canview, points, weights, _ = scene(np.random.default_rng(4), 6, uv_noise=0.01, depth_noise=0.06)
    keypoints = [Keypoints(rows=np.zeros(len(w), int), cols=np.zeros(len(w), int), scores=w.astype(np.float32),
                           canview=q.astype(np.float32), depth=p[:, 2].astype(np.float32), points=p,
                           grid_shape=(48, 48)) for q, p, w in zip(canview, points, weights)]
    batch = solve_viewpoints(keypoints, depth_weight=0.3, refine_max_deg=180.0)
    closed = solve_viewpoints(keypoints, depth_weight=1.0)
    for k, many, plain in zip(keypoints, batch, closed):
        one = solve_viewpoint(k, depth_weight=0.3, refine_max_deg=180.0)
        assert rotation_error(one.rotation, many.rotation) < 1e-10  # each object stops on its own steps
        assert rotation_error(many.rotation, plain.rotation) > 1e-6  # the refinement did something
        assert many.residual >= plain.residual - 1e-9  # the closed form minimises the unweighted 3D residual


def test_exp_so3_batch_matches_the_single_formula():
    omega = np.random.default_rng(5).normal(size=(7, 3))
    omega[0] = 0.0
    for w, r in zip(omega, exp_so3_batch(omega)):
        np.testing.assert_allclose(r, so3_exp(w), atol=1e-12)


@pytest.mark.parametrize("weight, max_deg, name", [(0.0, 30.0, "depth_weight"), (1.5, 30.0, "depth_weight"),
                                                   (float("nan"), 30.0, "depth_weight"),
                                                   (0.3, -1.0, "refine_max_deg"), (0.3, 181.0, "refine_max_deg")])
def test_bad_settings_are_named(weight, max_deg, name):
    with pytest.raises(ValueError, match=name):
        check_refine_settings(weight, max_deg)
    with pytest.raises(ValueError, match=name):
        DecodeConfig(depth_weight=weight, refine_max_deg=max_deg)
