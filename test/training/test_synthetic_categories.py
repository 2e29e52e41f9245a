"""Procedural meshes and categories: closed outward meshes, canonical frame, surface keypoints, name lists."""

import numpy as np
import pytest

from training.synthetic.categories import (
    CATEGORIES,
    EXTRA_CATEGORIES,
    NOVEL_CATEGORIES,
    SEEN_CATEGORIES,
    build_instance,
)
from training.synthetic.shapes import box, convex_hull, cylinder, sphere


def signed_volume(mesh) -> float:
    t = mesh.triangles()
    return float(np.sum(np.einsum("ij,ij->i", t[:, 0], np.cross(t[:, 1], t[:, 2]))) / 6.0)


@pytest.mark.parametrize("mesh, volume", [
    (box((0.1, -0.2, 0.3), (1.0, 2.0, 0.5)), 1.0),
    (cylinder((0, 0, 0), (0, 0, 2), 0.5, segments=64), np.pi * 0.25 * 2),
    (convex_hull(np.array([[x, y, z] for x in (0, 1) for y in (0, 2) for z in (0, 3)])), 6.0),
    (sphere((1, 1, 1), 1.0, segments=48), 4 / 3 * np.pi),
])
def test_meshes_are_closed_and_wound_outward(mesh, volume):
    # Positive signed volume close to the analytic one means closed and counter-clockwise from outside.
    assert signed_volume(mesh) == pytest.approx(volume, rel=0.02)
    edges = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)  # every edge shared by exactly two triangles


def test_tilted_cylinder_is_outward_too():
    mesh = cylinder((0.2, 0.1, -0.3), (1.0, -0.5, 0.7), 0.1, radius1=0.05, segments=10)
    assert signed_volume(mesh) > 0


def point_triangle_distance(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Distance (N,) of each point to the nearest of (F, 3, 3) triangles."""
    p = points[:, None, :]
    a, b, c = triangles[None, :, 0], triangles[None, :, 1], triangles[None, :, 2]
    n = np.cross(b - a, c - a)
    n_len = np.linalg.norm(n, axis=2, keepdims=True)
    n = n / np.maximum(n_len, 1e-15)
    plane = np.sum((p - a) * n, axis=2)
    foot = p - plane[..., None] * n
    inside = np.ones(plane.shape, bool)
    for q0, q1 in ((a, b), (b, c), (c, a)):
        inside &= np.sum(np.cross(q1 - q0, foot - q0) * n, axis=2) >= -1e-12
    best = np.where(inside & (n_len[..., 0] > 1e-15), np.abs(plane), np.inf)
    for q0, q1 in ((a, b), (b, c), (c, a)):
        d = q1 - q0
        t = np.clip(np.sum((p - q0) * d, axis=2) / np.maximum(np.sum(d * d, axis=2), 1e-15), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (q0 + t[..., None] * d), axis=2))
    return best.min(axis=1)


@pytest.mark.parametrize("category", sorted(CATEGORIES))
def test_instances_are_normalised_with_keypoints_on_surfaces(category):
    for seed in range(6):
        inst = build_instance(category, seed)
        v = inst.vertices()
        lo, hi = v.min(axis=0), v.max(axis=0)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert np.max(hi - lo) == pytest.approx(1.0)
        assert np.all(np.abs(inst.points) <= 0.5 + 1e-9)
        triangles = np.concatenate([p.mesh.triangles() for p in inst.parts])
        distance = point_triangle_distance(inst.points, triangles)
        assert np.all(distance < 1e-6), dict(zip(inst.names, distance.round(4)))


@pytest.mark.parametrize("category", sorted(CATEGORIES))
def test_names_are_fixed_ordered_subsets_and_counts_vary(category):
    spec = CATEGORIES[category]
    assert len(set(spec.keypoint_names)) == len(spec.keypoint_names)
    counts, seen = set(), set()
    for seed in range(60):
        inst = build_instance(category, seed)
        order = [spec.keypoint_names.index(n) for n in inst.names]
        assert order == sorted(order)
        counts.add(len(inst.names))
        seen |= set(inst.names)
    assert len(counts) >= 2, f"{category}: keypoint count never varies ({counts})"
    assert seen == set(spec.keypoint_names), f"{category}: never built {set(spec.keypoint_names) - seen}"


def test_chair_and_table_leg_layouts_vary_widely():
    chair_counts = {len(build_instance("chair", s).names) for s in range(80)}
    assert len(chair_counts) >= 4
    spokes = [s for s in range(80) if "spoke_0_end" in build_instance("chair", s).names]
    assert spokes, "no swivel chair among 80"


def test_build_is_deterministic_by_seed():
    a, b = build_instance("bicycle", 11), build_instance("bicycle", 11)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.vertices(), b.vertices())
    assert not np.array_equal(a.points, build_instance("bicycle", 12).points)


def kp(inst, name):
    return inst.points[inst.names.index(name)]


def test_canonical_frame_z_up_front_minus_y_left_plus_x():
    for seed in range(10):
        chair = build_instance("chair", seed)
        assert kp(chair, "back_top_left")[1] > kp(chair, "seat_front_left")[1]  # back at +y
        assert kp(chair, "back_top_left")[2] > kp(chair, "seat_front_left")[2]  # z up
        assert kp(chair, "seat_front_left")[0] > 0 > kp(chair, "seat_front_right")[0]  # own left at +x
        car = build_instance("car", seed)
        assert kp(car, "front_light_left")[1] < kp(car, "rear_light_left")[1]
        assert kp(car, "wheel_front_left")[0] > 0 > kp(car, "wheel_front_right")[0]
        plane = build_instance("aeroplane", seed)
        assert kp(plane, "nose_tip")[1] == pytest.approx(plane.vertices()[:, 1].min())  # the front-most point
        tv = build_instance("tvmonitor", seed)
        assert kp(tv, "screen_top_left")[1] < kp(tv, "back_top_left")[1]


def test_novel_categories_are_held_out():
    assert len(NOVEL_CATEGORIES) >= 3
    assert len(SEEN_CATEGORIES) + len(NOVEL_CATEGORIES) + len(EXTRA_CATEGORIES) == len(CATEGORIES)
    assert set(SEEN_CATEGORIES) | set(NOVEL_CATEGORIES) | set(EXTRA_CATEGORIES) == set(CATEGORIES)
    assert not set(NOVEL_CATEGORIES) & set(SEEN_CATEGORIES)
    assert not set(EXTRA_CATEGORIES) & (set(SEEN_CATEGORIES) | set(NOVEL_CATEGORIES))
    assert len(CATEGORIES) >= 12


def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="unknown category"):
        build_instance("unicorn", 0)
    with pytest.raises(ValueError, match="seed"):
        build_instance("chair", -1)
    with pytest.raises(ValueError, match="box size"):
        box((0, 0, 0), (1, 0, 1))
