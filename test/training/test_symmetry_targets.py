"""Symmetry per instance, per-view effective symmetry, folded targets and the k-fold canview loss (issue 13)."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest
import torch

from starmap_ros.core.geometry import rot_z, rotation_error, rotation_from_viewpoint, viewpoint_from_rotation
from starmap_ros.core.symmetry import Symmetry
from training.dataset import StarMapDataset
from training.losses import LossConfig, stack_terms, starmap_loss, symmetric_canview_error
from training.records import SampleRecord, Viewpoint
from training.symmetry_targets import fold_labels, record_view_symmetry
from training.synthetic.categories import build_instance
from training.synthetic.renderer import Camera
from training.synthetic.scene import SceneObject, render_scene
from training.targets import TargetConfig

SMALL = TargetConfig(input_size=64, output_size=16, sigma=1.0)


def _instances(category, count=40):
    return [build_instance(category, seed) for seed in range(count)]


def test_instances_declare_their_geometric_symmetry():
    bottles = _instances("bottle")
    assert all(b.symmetry.kind == "continuous" for b in bottles)
    for b in bottles:
        parts = {p.name for p in b.parts}
        expected = "+".join(n for n in ("label", "handle") if n in parts)
        assert b.symmetry.broken_by == expected and [n for n, _ in b.features] == [n for n in expected.split("+") if n]
    tables = {t.symmetry.to_text() for t in _instances("diningtable")}
    assert tables == {"discrete:2", "discrete:4", "none"}  # rectangular, round on 4 legs/spokes, round tripod
    for category in ("cabinet", "tvmonitor", "car", "chair", "sofa", "bookshelf"):
        assert {i.symmetry.kind for i in _instances(category, 10)} == {"none"}, category
    for bench in _instances("bench", 20):
        has_back = any(p.name == "back" for p in bench.parts)
        assert bench.symmetry.to_text() == ("none" if has_back else "discrete:2")


def _bottle_with_label_only():
    for seed in range(100):
        inst = build_instance("bottle", seed)
        if inst.symmetry.broken_by == "label":
            return inst
    raise AssertionError("no labelled bottle without a handle in 100 seeds")


@pytest.mark.parametrize("azimuth, expected", [(0.0, "none"), (np.pi, "continuous")])
def test_view_symmetry_follows_the_label_visibility(azimuth, expected):
    inst = _bottle_with_label_only()
    obj = SceneObject(inst, rotation_from_viewpoint(azimuth, 0.2, 0.0), np.array([0.0, 0.0, -3.0]))
    camera = Camera(96, 96, 150.0, 47.5, 47.5)
    _, (record,), _ = render_scene([obj], camera)
    assert record.extra["symmetry"] == "continuous|broken_by=label"
    assert record.extra["view_symmetry"] == expected  # label on the front (-y) faces the camera at azimuth 0


def _record(rotation, canonical, image_path, view_symmetry):
    """A 64 x 64 record whose keypoints are the projection of ``rotation @ canonical`` (orthographic-ish)."""
    view = canonical @ rotation.T
    xy = 32.0 + 40.0 * view[:, :2] * [1.0, -1.0]
    a, e, t = viewpoint_from_rotation(rotation)
    return SampleRecord(image_path, (64, 64), "bottle", "bottle-0", (12.0, 12.0, 52.0, 52.0),
                        Viewpoint(a, e, t, 3.0, 120.0, (31.5, 31.5)), ((120.0, 0, 31.5), (0, 120.0, 31.5), (0, 0, 1)),
                        tuple(f"k{i}" for i in range(len(xy))), tuple(map(tuple, xy)), (True,) * len(xy),
                        tuple(map(tuple, canonical)), tuple(view[:, 2] * 40.0), extra={"view_symmetry": view_symmetry})


def test_folded_targets_are_identical_for_views_that_differ_by_the_symmetry(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.full((64, 64, 3), 90, np.uint8))
    rng = np.random.default_rng(3)
    canonical = rng.uniform(-0.4, 0.4, size=(6, 3))
    r1 = rotation_from_viewpoint(0.4, 0.3, 0.1)
    phi = 1.3
    # The same image: R2 = R1 rot_z(phi) with the canonical points turned by -phi give the same view points.
    r2, canonical2 = r1 @ rot_z(phi), canonical @ rot_z(phi)
    records = [_record(r1, canonical, "a.png", "continuous"), _record(r2, canonical2, "a.png", "continuous")]
    folded = StarMapDataset(records, tmp_path, SMALL, fold_symmetry=True)
    a, b = folded[0], folded[1]
    assert torch.allclose(a["target"], b["target"], atol=1e-5) and torch.equal(a["mask"], b["mask"])
    assert rotation_error(a["rotation"].double().numpy(), b["rotation"].double().numpy()) < 1e-5
    plain = StarMapDataset(records, tmp_path, SMALL)
    assert not torch.allclose(plain[0]["target"], plain[1]["target"], atol=1e-3)  # unfolded they contradict
    assert a["symmetry_order"] == 0 and a["fold_order"] == 1


def test_fold_labels_turns_front_toward_the_camera_and_keeps_view_points():
    r = rotation_from_viewpoint(2.5, 0.4, -0.2)
    points = np.random.default_rng(0).uniform(-0.5, 0.5, size=(5, 3))
    folded, turned, order = fold_labels(r, points, Symmetry.continuous())
    assert order == 1 and np.allclose(turned @ folded.T, points @ r.T)  # the same physical points
    azimuth, elevation, theta = viewpoint_from_rotation(folded)  # front toward the camera: azimuth 0
    assert min(azimuth, 2 * np.pi - azimuth) < 1e-9 and np.allclose([elevation, theta], [0.4, -0.2])
    assert fold_labels(r, points, Symmetry.discrete(4))[2] == 4
    assert np.array_equal(fold_labels(r, points, Symmetry())[1], points)


def _rotated_xy(target, angle):
    out = target.clone()
    c, s = np.cos(angle), np.sin(angle)
    out[:, 1], out[:, 2] = c * target[:, 1] - s * target[:, 2], s * target[:, 1] + c * target[:, 2]
    return out


@pytest.mark.parametrize("order", [2, 4])
def test_kfold_canview_loss_is_invariant_to_the_k_equivalents(order):
    torch.manual_seed(0)
    output, target = torch.randn(3, 5, 8, 8), torch.randn(3, 5, 8, 8)
    mask = (torch.rand(3, 5, 8, 8) < 0.2).float()
    folds = torch.full((3,), order)
    reference = stack_terms(output, target, mask, folds)["canview"]
    for j in range(1, order):
        turned = target.clone()
        turned[1] = _rotated_xy(target, 2 * np.pi * j / order)[1]  # one object takes another equivalent
        assert torch.allclose(stack_terms(output, turned, mask, folds)["canview"], reference, atol=1e-6)
    off = _rotated_xy(target, np.pi / order)  # half a symmetry step: not an equivalent
    assert not torch.allclose(stack_terms(output, off, mask, folds)["canview"], reference, atol=1e-3)


def test_kfold_minimum_is_per_object_and_order_one_is_the_plain_term():
    torch.manual_seed(1)
    output, target = torch.randn(2, 5, 6, 6), torch.randn(2, 5, 6, 6)
    mask = (torch.rand(2, 5, 6, 6) < 0.3).float()
    plain = stack_terms(output, target, mask)["canview"]
    ones = symmetric_canview_error(output[:, 1:4], target[:, 1:4], mask[:, 1:4], torch.ones(2))
    assert torch.allclose(plain, ones, atol=1e-6)
    # Per object: the 2-fold minimum never exceeds the plain error, and matching the turned target is free.
    perfect = _rotated_xy(target, np.pi)
    loss = starmap_loss([perfect], target, mask, 3, LossConfig(), torch.full((2,), 2))
    assert float(loss["canview"]) < 1e-10 < float(starmap_loss([perfect], target, mask, 3)["canview"])


def test_record_view_symmetry_fallbacks():
    base = _record(np.eye(3), np.zeros((3, 3)), "a.png", "discrete:2")
    assert record_view_symmetry(base) == Symmetry.discrete(2)
    declared = dataclasses.replace(base, extra={"symmetry": "continuous|broken_by=label"})
    assert record_view_symmetry(declared).kind == "none"  # visibility unknown: the label may be seen
    assert record_view_symmetry(dataclasses.replace(base, extra={"symmetry": "discrete:4"})) == Symmetry.discrete(4)
    assert record_view_symmetry(dataclasses.replace(base, extra={})).kind == "none"


def test_export_writes_the_category_symmetry_table():
    from starmap_ros.runtime.model_spec import ModelSpec
    from training.export import with_symmetries

    spec = with_symmetries(ModelSpec.for_model(64, 16))
    assert ModelSpec.from_metadata(spec.to_metadata()).symmetries()["diningtable"] == "discrete:2"
    with pytest.raises(ValueError, match="symmetry"):
        with_symmetries(ModelSpec.for_model(64, 16), {"cup": "discrete:3"})
