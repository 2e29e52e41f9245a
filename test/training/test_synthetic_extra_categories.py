"""The opt-in extra categories (motorbike, train): deterministic, normalised, front toward -y, honest symmetry,
every keypoint name built, and the default seen / novel split untouched."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from training.synthetic.categories import (
    CATEGORIES,
    EXTRA_CATEGORIES,
    NOVEL_CATEGORIES,
    SEEN_CATEGORIES,
    build_instance,
)
from training.synthetic.motorbike import MOTORBIKE_KEYPOINTS
from training.synthetic.railway import TRAIN_KEYPOINTS


def kp(inst, name):
    return inst.points[inst.names.index(name)]


def test_default_split_is_unchanged_and_extras_are_registered():
    assert SEEN_CATEGORIES == ("aeroplane", "bicycle", "bottle", "bus", "car", "chair", "diningtable", "sofa",
                               "tvmonitor", "bench", "cabinet")
    assert EXTRA_CATEGORIES == ("motorbike", "train")
    assert CATEGORIES["motorbike"].keypoint_names == MOTORBIKE_KEYPOINTS
    assert CATEGORIES["train"].keypoint_names == TRAIN_KEYPOINTS
    assert not set(EXTRA_CATEGORIES) & (set(SEEN_CATEGORIES) | set(NOVEL_CATEGORIES))


@pytest.mark.parametrize("category", EXTRA_CATEGORIES)
def test_builds_are_deterministic_and_seeds_differ(category):
    a, b = build_instance(category, 7), build_instance(category, 7)
    assert a.names == b.names
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.vertices(), b.vertices())
    others = [build_instance(category, s) for s in (8, 9)]
    for other in others:
        assert not (other.vertices().shape == a.vertices().shape and np.allclose(other.vertices(), a.vertices()))
    assert not np.allclose(others[0].points[:4], a.points[:4])


@pytest.mark.parametrize("category", EXTRA_CATEGORIES)
def test_instances_are_normalised(category):
    for seed in range(10):
        inst = build_instance(category, seed)
        v = inst.vertices()
        lo, hi = v.min(axis=0), v.max(axis=0)
        assert np.max(hi - lo) == pytest.approx(1.0)
        np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
        assert np.all(np.abs(v) <= 0.5 + 1e-9) and np.all(np.abs(inst.points) <= 0.5 + 1e-9)
        assert np.argmax(hi - lo) == 1  # both are longest front to back


def test_motorbike_front_is_minus_y_and_left_is_plus_x():
    for seed in range(20):
        bike = build_instance("motorbike", seed)
        headlight = kp(bike, "headlight")
        others = [n for n in bike.names if not n.startswith("wheel_front")]
        assert headlight[1] == pytest.approx(min(kp(bike, n)[1] for n in others))  # front-most but the hub
        assert kp(bike, "wheel_front_left")[1] < kp(bike, "wheel_back_left")[1]
        assert kp(bike, "seat_front")[1] < kp(bike, "seat_back")[1]
        for part in ("wheel_front", "wheel_back", "handle", "footrest"):
            assert kp(bike, f"{part}_left")[0] > 0 > kp(bike, f"{part}_right")[0]
        assert kp(bike, "handle_left")[2] > kp(bike, "seat_front")[2] > kp(bike, "wheel_back_left")[2]
        if "exhaust_back_end" in bike.names:
            assert kp(bike, "exhaust_back_end")[0] < 0  # the silencer on the right
        assert bike.symmetry.to_text() == "none"


def test_motorbike_has_motorbike_proportions():
    for seed in range(20):
        bike = build_instance("motorbike", seed)
        v = bike.vertices()
        size = v.max(axis=0) - v.min(axis=0)
        wheelbase = kp(bike, "wheel_back_left")[1] - kp(bike, "wheel_front_left")[1]
        radius = kp(bike, "wheel_front_left")[2] - v[:, 2].min()
        assert 3.8 < wheelbase / radius < 5.6
        assert 0.25 < size[0] < 0.55 and 0.4 < size[2] < 0.85  # narrow, lower than long
        tyres = [p.mesh.vertices for p in bike.parts if p.name == "tyre"]
        widths = [float(np.ptp(t[:, 0])) for t in tyres]
        assert min(widths) > 0.05 * wheelbase  # much fatter than a bicycle's tyre


def test_train_nose_is_front_and_length_runs_along_y():
    for seed in range(30):
        train = build_instance("train", seed)
        v = train.vertices()
        size = v.max(axis=0) - v.min(axis=0)
        assert size[1] == pytest.approx(1.0) and size[1] >= 2.5 * size[0] and size[1] > size[2]
        nose = kp(train, "nose_tip")
        assert nose[1] <= train.points[:, 1].min() + 1e-9
        assert nose[1] < kp(train, "tail_tip")[1]
        assert kp(train, "windscreen_top_left")[2] > kp(train, "windscreen_bottom_left")[2] > nose[2]
        for part in ("windscreen_top", "front_bottom", "back_top", "wheel_front", "wheel_back"):
            assert kp(train, f"{part}_left")[0] > 0 > kp(train, f"{part}_right")[0]
        assert kp(train, "wheel_front_left")[1] < 0 < kp(train, "wheel_back_left")[1]


def half_turn_residual(inst) -> float:
    """The largest distance from a vertex turned half way about z to the nearest vertex of the instance."""
    v = inst.vertices()
    turned = v * np.array([-1.0, -1.0, 1.0])
    return float(cKDTree(v).query(turned)[0].max())


def test_train_symmetry_is_declared_honestly():
    kinds = set()
    for seed in range(30):
        train = build_instance("train", seed)
        kinds.add(train.symmetry.to_text())
        if train.symmetry.to_text() == "discrete:2":  # double-ended: the half turn maps the mesh onto itself
            assert half_turn_residual(train) < 1e-9
        else:
            assert train.symmetry.to_text() == "none"
            assert half_turn_residual(train) > 1e-3
    assert kinds == {"none", "discrete:2"}


@pytest.mark.parametrize("category", EXTRA_CATEGORIES)
def test_every_name_occurs_so_templates_can_be_computed(category):
    names = CATEGORIES[category].keypoint_names
    counts = dict.fromkeys(names, 0)
    for seed in range(200):
        for name in build_instance(category, seed).names:
            counts[name] += 1
    assert min(counts.values()) >= 20, counts
