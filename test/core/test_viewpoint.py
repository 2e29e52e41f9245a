"""Viewpoint solvers: the end-to-end synthetic check from conventions alone, PnP, degenerate inputs."""

import numpy as np
import pytest

from starmap_ros.core.decode import Keypoints, decode
from starmap_ros.core.depth_refine import DEPTH_WEIGHT
from starmap_ros.core.geometry import rotation_error, rotation_from_viewpoint
from starmap_ros.core.viewpoint import estimate_rotation, solve_viewpoint, solve_viewpoints

from .synthetic_maps import render_output


def random_viewpoints(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0, 2 * np.pi, n), rng.uniform(np.radians(-10), np.radians(60), n),
                     rng.uniform(np.radians(-20), np.radians(20), n)], axis=1)


def end_to_end_errors_deg(method, n=300, grid=64, depth_weight=DEPTH_WEIGHT):
    errors = []
    for a, e, t in random_viewpoints(n):
        rotation = estimate_rotation(render_output(a, e, t, grid=grid), 0.05, method=method,
                                     depth_weight=depth_weight)
        errors.append(np.inf if rotation is None else
                      np.degrees(rotation_error(rotation, rotation_from_viewpoint(a, e, t))))
    return np.asarray(errors)


def test_end_to_end_depth_recovers_rotation_within_3_degrees():
    errors = end_to_end_errors_deg("depth")
    assert np.all(np.isfinite(errors))
    assert np.median(errors) < 1.5
    assert errors.max() < 3.0, f"max {errors.max():.2f} deg"


def test_end_to_end_small_grid_preset():
    errors = end_to_end_errors_deg("depth", n=100, grid=32)
    assert np.median(errors) < 3.0


def test_end_to_end_pnp_recovers_rotation():
    errors = end_to_end_errors_deg("pnp", n=200)
    assert np.median(errors) < 3.0


def make_keypoints(canview, points, scores=None):
    n = len(canview)
    scores = np.ones(n) if scores is None else np.asarray(scores, dtype=float)
    return Keypoints(np.zeros(n, int), np.zeros(n, int), scores, np.asarray(canview, float).reshape(-1, 3),
                     np.zeros(n), np.asarray(points, float).reshape(-1, 3), (64, 64))


@pytest.mark.parametrize("n", [0, 1, 2])
def test_too_few_keypoints_give_none(n):
    q = np.random.default_rng(0).normal(size=(n, 3))
    assert solve_viewpoint(make_keypoints(q, q)) is None


def test_min_keypoints_respected():
    q = np.random.default_rng(1).normal(size=(4, 3))
    assert solve_viewpoint(make_keypoints(q, q), min_keypoints=5) is None
    assert solve_viewpoint(make_keypoints(q, q), min_keypoints=4) is not None


@pytest.mark.parametrize("method", ["depth", "pnp"])
def test_collinear_points_give_none(method):
    q = np.outer(np.linspace(-0.5, 0.5, 6), [1.0, 0.5, 0.2])
    assert solve_viewpoint(make_keypoints(q, q), method=method) is None


def test_nan_points_are_ignored_or_none():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(5, 3))
    p = q.copy()
    p[0] = np.nan
    sol = solve_viewpoint(make_keypoints(q, p))
    assert sol is not None and sol.num_keypoints == 4
    p[:3] = np.nan
    assert solve_viewpoint(make_keypoints(q, p)) is None


def test_unknown_method_raises():
    with pytest.raises(ValueError, match="depth"):
        solve_viewpoint(make_keypoints(np.eye(3), np.eye(3)), method="ransac")


def test_empty_output_gives_none():
    assert estimate_rotation(np.zeros((5, 64, 64), np.float32)) is None


def test_solution_scale_and_residual():
    out = render_output(0.5, 0.3, 0.1, scale=0.55)
    sol = solve_viewpoint(decode(out, 0.05))
    assert sol is not None and abs(sol.scale - 0.55) < 0.03
    assert sol.residual < 0.02 and np.linalg.det(sol.rotation) == pytest.approx(1.0)


@pytest.mark.parametrize("method", ["depth", "pnp"])
def test_batched_solve_equals_single(method):
    outputs = [render_output(a, e, t) for a, e, t in random_viewpoints(20, seed=3)]
    outputs.append(np.zeros((5, 64, 64), np.float32))  # no peaks: None in both
    collinear = np.zeros((5, 64, 64), np.float32)
    for i, c in enumerate((10, 20, 30, 40)):
        collinear[0, 32, c] = 1.0
        collinear[1:4, 32, c] = [0.1 * i, 0.2 * i, 0.0]
    outputs.append(collinear)
    keypoints = [decode(o, 0.05) for o in outputs]
    batch = solve_viewpoints(keypoints, method)
    for k, b in zip(keypoints, batch):
        single = solve_viewpoint(k, method)
        assert (single is None) == (b is None)
        if single is not None:
            assert rotation_error(single.rotation, b.rotation) < 1e-9
            assert abs(single.scale - b.scale) < 1e-9 and abs(single.residual - b.residual) < 1e-9
            np.testing.assert_allclose(single.translation, b.translation, atol=1e-9)
