"""Geometry conventions: viewpoints, rotation error, similarity transform, optical frame, quaternions."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from starmap_ros.core import geometry as g

angles = st.floats(-np.pi, np.pi, allow_nan=False)
elevations = st.floats(-1.45, 1.45, allow_nan=False)


def random_rotation(rng):
    q = rng.normal(size=4)
    return g.matrix_from_quaternion(q)


def test_front_faces_camera_at_azimuth_zero():
    r = g.rotation_from_viewpoint(0.0, 0.0, 0.0)
    np.testing.assert_allclose(r @ [0, -1, 0], [0, 0, 1], atol=1e-12)  # front -> toward camera
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 1, 0], atol=1e-12)  # canonical up -> view up
    np.testing.assert_allclose(r @ [1, 0, 0], [1, 0, 0], atol=1e-12)


def test_top_view_at_elevation_ninety():
    r = g.rotation_from_viewpoint(0.0, np.pi / 2, 0.0)
    np.testing.assert_allclose(r @ [0, 0, 1], [0, 0, 1], atol=1e-12)  # looking down: up points at the camera


@settings(max_examples=300, deadline=None)
@given(angles, elevations, angles)
def test_viewpoint_round_trip(a, e, t):
    r = g.rotation_from_viewpoint(a, e, t)
    a2, e2, t2 = g.viewpoint_from_rotation(r)
    assert abs(e2 - e) < 1e-9
    assert abs((a2 - a + np.pi) % (2 * np.pi) - np.pi) < 1e-8
    assert abs((t2 - t + np.pi) % (2 * np.pi) - np.pi) < 1e-8


@pytest.mark.parametrize("elevation", [np.pi / 2, -np.pi / 2])
def test_viewpoint_at_poles_still_reproduces_rotation(elevation):
    r = g.rotation_from_viewpoint(1.1, elevation, 0.4)
    assert g.rotation_error(g.rotation_from_viewpoint(*g.viewpoint_from_rotation(r)), r) < 1e-9


def test_flip_maps_viewpoint_as_designed():
    flip = np.diag([-1.0, 1.0, 1.0])
    r = g.rotation_from_viewpoint(0.7, 0.3, 0.2)
    assert g.rotation_error(flip @ r @ flip, g.rotation_from_viewpoint(-0.7, 0.3, -0.2)) < 1e-12


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, np.pi, allow_nan=False), st.integers(0, 2**31))
def test_rotation_error_is_angle_of_relative_rotation(angle, seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    delta = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k  # Rodrigues
    base = random_rotation(rng)
    assert abs(g.rotation_error(base, base @ delta) - angle) < 1e-7


def test_rotation_error_small_angle_precision():
    assert abs(g.rotation_error(np.eye(3), g.rot_z(1e-7)) - 1e-7) < 1e-12


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.05, 20.0), st.integers(3, 30))
def test_similarity_exact_recovery(seed, scale, n):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(n, 3))
    rot = random_rotation(rng)
    t = rng.normal(size=3) * 5
    w = rng.uniform(0.1, 1.0, size=n)
    s, r, tt = g.similarity_transform(src, scale * src @ rot.T + t, w)
    assert abs(s - scale) < 1e-9 * max(1.0, scale)
    assert g.rotation_error(r, rot) < 1e-9
    np.testing.assert_allclose(tt, t, atol=1e-8)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31))
def test_similarity_under_noise_and_downweighted_outliers(seed):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.5, 0.5, size=(20, 3))
    rot = random_rotation(rng)
    dst = 0.6 * src @ rot.T + 0.01 * rng.normal(size=src.shape)
    weights = np.ones(20)
    dst[:3] += rng.normal(size=(3, 3))  # gross outliers ...
    weights[:3] = 1e-4  # ... with the low scores a network would give them
    _, r, _ = g.similarity_transform(src, dst, weights)
    assert np.degrees(g.rotation_error(r, rot)) < 5.0


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31))
def test_similarity_never_returns_reflection(seed):
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(6, 3))
    dst = src * np.array([-1.0, 1.0, 1.0]) + 0.1 * rng.normal(size=(6, 3))  # a mirror image
    _, r, _ = g.similarity_transform(src, dst)
    assert abs(np.linalg.det(r) - 1.0) < 1e-9
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("src", [
    np.zeros((0, 3)), np.zeros((1, 3)), np.zeros((2, 3)),
    np.zeros((5, 3)),  # coincident
    np.outer(np.arange(5.0), [1.0, 2.0, 3.0]),  # collinear
])
def test_similarity_degenerate_inputs_raise(src):
    with pytest.raises(ValueError):
        g.similarity_transform(src, src)


def test_similarity_nan_raises_clearly():
    src = np.random.default_rng(0).normal(size=(5, 3))
    bad = src.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        g.similarity_transform(bad, src)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        g.similarity_transform(src[:, :2], src[:, :2])


def test_view_to_optical():
    r = g.rotation_from_viewpoint(0.3, 0.2, 0.1)
    ro = g.view_to_optical(r)
    np.testing.assert_allclose(ro, np.diag([1, -1, -1]) @ r)
    np.testing.assert_allclose(g.optical_to_view(ro), r)
    # Canonical up maps to view up, i.e. optical -y (image up).
    np.testing.assert_allclose(g.view_to_optical(g.rotation_from_viewpoint(0, 0, 0)) @ [0, 0, 1], [0, -1, 0],
                               atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31))
def test_quaternion_round_trip(seed):
    r = random_rotation(np.random.default_rng(seed))
    q = g.quaternion_from_matrix(r)
    assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(g.matrix_from_quaternion(q), r, atol=1e-12)


def test_quaternion_order_is_xyzw():
    q = g.quaternion_from_matrix(g.rot_z(np.pi / 2))
    np.testing.assert_allclose(q, [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)], atol=1e-12)
    q = g.quaternion_from_matrix(g.rot_x(np.pi))  # 180 degrees: w = 0 branch
    np.testing.assert_allclose(np.abs(q), [1, 0, 0, 0], atol=1e-12)


def test_quaternion_bad_input():
    with pytest.raises(ValueError):
        g.quaternion_from_matrix(np.full((3, 3), np.nan))
    with pytest.raises(ValueError):
        g.matrix_from_quaternion([0, 0, 0, 0])
