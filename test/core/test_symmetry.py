"""Symmetry: text form, equivalents, symmetry-aware error and the canonical representative."""

from __future__ import annotations

import math

import numpy as np
import pytest

from starmap_ros.core.geometry import rot_x, rot_z, rotation_error, rotation_from_viewpoint
from starmap_ros.core.symmetry import (
    NO_SYMMETRY,
    Symmetry,
    canonical_representative,
    equivalent_rotations,
    nearest_equivalent,
    symmetry_aware_error,
    up_axis_angle,
)

VIEW = rotation_from_viewpoint(0.7, 0.3, 0.1)


@pytest.mark.parametrize("text", ["none", "discrete:2", "discrete:4", "continuous", "continuous|broken_by=label",
                                  "discrete:2|broken_by=handle"])
def test_text_round_trip(text):
    assert Symmetry.from_text(text).to_text() == text


@pytest.mark.parametrize("text", ["discrete:3", "round", "continuous|handle", "discrete:x", "none|broken_by="])
def test_bad_text_names_the_input(text):
    with pytest.raises(ValueError, match="symmetry"):
        Symmetry.from_text(text)


def test_visibility_breaks_the_symmetry():
    bottle = Symmetry.continuous(broken_by="label")
    assert bottle.effective(breaking_feature_visible=True) == NO_SYMMETRY
    assert bottle.effective(breaking_feature_visible=False) == Symmetry.continuous()
    assert Symmetry.continuous().effective(True) == Symmetry.continuous()  # nothing breaks it


def test_symmetric_equivalent_has_zero_error_and_plain_error_does_not():
    for symmetry, turn in ((Symmetry.discrete(2), math.pi), (Symmetry.discrete(4), math.pi / 2),
                           (Symmetry.continuous(), 1.234)):
        equivalent = VIEW @ rot_z(turn)
        assert symmetry_aware_error(equivalent, VIEW, symmetry) == pytest.approx(0.0, abs=1e-7)
        assert rotation_error(equivalent, VIEW) == pytest.approx(min(turn, 2 * math.pi - turn), abs=1e-7)


def test_discrete_error_is_the_residual_after_the_nearest_equivalent():
    # 180 deg + 10 deg about up, 2-fold symmetric: 10 deg left; 4-fold turn of 100 deg: 10 deg left
    assert symmetry_aware_error(VIEW @ rot_z(math.radians(190)), VIEW, Symmetry.discrete(2)) == \
        pytest.approx(math.radians(10), abs=1e-7)
    assert symmetry_aware_error(VIEW @ rot_z(math.radians(100)), VIEW, Symmetry.discrete(4)) == \
        pytest.approx(math.radians(10), abs=1e-7)


def test_continuous_error_is_the_tilt_of_the_up_axis():
    tilted = VIEW @ rot_x(math.radians(20)) @ rot_z(2.0)
    assert symmetry_aware_error(tilted, VIEW, Symmetry.continuous()) == pytest.approx(math.radians(20), abs=1e-7)
    assert up_axis_angle(VIEW, VIEW) == pytest.approx(0.0, abs=1e-7)


def test_equivalent_rotations_are_proper_and_distinct():
    rotations = equivalent_rotations(VIEW, Symmetry.discrete(4))
    assert rotations.shape == (4, 3, 3)
    for r in rotations:
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
    assert len({round(rotation_error(rotations[0], r), 6) for r in rotations}) == 3  # 0, 90, 180 deg
    with pytest.raises(ValueError, match="continuous"):
        equivalent_rotations(VIEW, Symmetry.continuous())


@pytest.mark.parametrize("symmetry,turns", [(Symmetry.continuous(), (0.3, 1.9, -2.5)),
                                            (Symmetry.discrete(2), (math.pi,)),
                                            (Symmetry.discrete(4), (math.pi / 2, math.pi, -math.pi / 2))])
def test_representative_is_the_same_for_every_equivalent(symmetry, turns):
    reference = canonical_representative(VIEW, symmetry)
    for turn in turns:
        np.testing.assert_allclose(canonical_representative(VIEW @ rot_z(turn), symmetry), reference, atol=1e-9)
    assert symmetry_aware_error(reference, VIEW, symmetry) == pytest.approx(0.0, abs=1e-7)


def test_continuous_representative_faces_the_camera():
    # azimuth 0 in the Pascal3D+ convention: the front (canonical -y) points at the camera, so the
    # representative of any azimuth equals the azimuth-0 rotation at the same elevation and in-plane angle
    for azimuth in (0.4, 2.0, -1.0):
        rep = canonical_representative(rotation_from_viewpoint(azimuth, 0.3, 0.1), Symmetry.continuous())
        np.testing.assert_allclose(rep, rotation_from_viewpoint(0.0, 0.3, 0.1), atol=1e-9)


def test_paired_errors_side_by_side():
    from starmap_ros.core.symmetry import paired_errors

    gt = rotation_from_viewpoint(0.3, 0.4, 0.1)
    half_turn = gt @ rot_z(np.pi)
    slightly_off = rotation_from_viewpoint(0.35, 0.4, 0.1)
    plain, aware = paired_errors([half_turn, half_turn, None, slightly_off], [gt] * 4,
                                 ["discrete:2", "none", Symmetry.continuous(), "continuous"])
    assert np.isclose(plain[0], np.pi) and aware[0] < 1e-9  # the symmetric equivalent costs nothing
    assert np.isclose(aware[1], np.pi)  # no symmetry: the plain error
    assert np.isnan(plain[2]) and np.isnan(aware[2])
    assert aware[3] < 1e-9 < plain[3]  # a pure azimuth error under a continuous symmetry: up axes agree


@pytest.mark.parametrize("text", ["none", "discrete:2", "discrete:4", "continuous"])
def test_nearest_equivalent_is_an_equivalent_at_the_symmetry_aware_error(text):
    symmetry = Symmetry.from_text(text)
    rng = np.random.default_rng(3)
    for _ in range(20):
        gt = rotation_from_viewpoint(*rng.uniform(-math.pi, math.pi, 3))
        pred = gt @ rot_z(rng.uniform(-math.pi, math.pi)) @ rot_x(rng.normal(0.0, 0.3))
        nearest = nearest_equivalent(pred, gt, symmetry)
        assert rotation_error(pred, nearest) == pytest.approx(symmetry_aware_error(pred, gt, symmetry), abs=1e-9)
        turn = gt.T @ nearest  # an equivalent is gt @ rot_z(phi): a pure turn about the canonical z axis
        assert turn[2, 2] == pytest.approx(1.0, abs=1e-9)
        if symmetry.kind == "none":
            assert np.allclose(nearest, gt)
        if symmetry.kind == "discrete":
            phi = math.atan2(turn[1, 0], turn[0, 0])
            steps = phi / (2.0 * math.pi / symmetry.order)
            assert steps == pytest.approx(round(steps), abs=1e-9)
