"""StarMap targets and the geometric augmentations: the targets decode through the core to the GT rotation."""

from __future__ import annotations

import numpy as np
import pytest

from starmap_ros.core.crop import CropTransform, crop_to_grid, crop_transform_for_box
from starmap_ros.core.decode import decode
from starmap_ros.core.geometry import rot_z, rotation_error, rotation_from_viewpoint, viewpoint_from_rotation
from starmap_ros.core.viewpoint import estimate_rotation
from test.training import pascal_fixtures as fx
from training.augment import (
    IDENTITY,
    Augmentation,
    augment_rotation,
    augment_transform,
    flip_viewpoint,
    left_right_permutation,
    swap_left_right,
)
from training.readers import PascalCamera, read_pascal3d
from training.records import SampleRecord, Viewpoint
from training.targets import TargetConfig, gaussian_heatmap, make_targets, render_targets

CONFIG = TargetConfig()


def generated_record(rng: np.random.Generator, num_keypoints: int = 12) -> SampleRecord:
    """An object of random canonical keypoints seen from a random Pascal3D+-style camera (no image needed)."""
    canonical = rng.uniform(-0.5, 0.5, size=(num_keypoints, 3))
    az, el, th = rng.uniform(0, 2 * np.pi), rng.uniform(-0.2, 1.0), rng.uniform(-0.35, 0.35)
    camera = PascalCamera(az, el, th, distance=rng.uniform(15, 30), focal_px=rng.uniform(1500, 3000),
                          principal=(320.0, 240.0))
    xy, _ = camera.project(canonical)
    depth = camera.relative_depth_px(canonical, np.zeros(3))
    visible = rng.uniform(size=num_keypoints) > 0.2
    box = (*xy.min(axis=0), *xy.max(axis=0))
    return SampleRecord(
        image_path="none.png", image_size=(640, 480), category="thing", instance="0", box=box,
        viewpoint=Viewpoint(az, el, th, camera.distance, camera.focal_px, camera.principal),
        intrinsics=tuple(map(tuple, camera.intrinsics())), keypoint_names=tuple(f"k{i}" for i in range(num_keypoints)),
        keypoints_2d=tuple(map(tuple, xy)), visible=tuple(bool(v) for v in visible),
        keypoints_3d=tuple(map(tuple, canonical)), keypoint_depth_px=tuple(depth))


def _targets(record: SampleRecord, aug: Augmentation = IDENTITY, config: TargetConfig = CONFIG):
    a = record.arrays()
    transform = augment_transform(crop_transform_for_box(record.box, config.input_size, config.crop_scale), aug)
    return make_targets(a["xy"], a["visible"], a["canonical"], a["depth_px"], transform, config, flip=aug.flip)


def _median_error_deg(records, aug_of, gt_of) -> float:
    errors = []
    for i, rec in enumerate(records):
        target, _ = _targets(rec, aug_of(i))
        rotation = estimate_rotation(target, threshold=0.05)
        errors.append(np.pi if rotation is None else rotation_error(rotation, gt_of(rec, aug_of(i))))
    return float(np.degrees(np.median(errors)))


@pytest.fixture(scope="module")
def generated():
    rng = np.random.default_rng(7)
    return [generated_record(rng) for _ in range(40)]


@pytest.fixture(scope="module")
def fixture_records(tmp_path_factory):
    root = tmp_path_factory.mktemp("pascal3d")
    fx.write_pascal3d_fixture(root)
    return [r for r in read_pascal3d(root, categories=("car", "chair")) if r.extra["viewpoint_annotated"]]


def test_targets_decode_to_ground_truth_rotation(generated, fixture_records):
    for records in (generated, fixture_records):
        med = _median_error_deg(records, lambda i: Augmentation(), lambda r, a: r.rotation())
        assert med < 3.0


def test_in_plane_rotation_augmentation_rotates_the_ground_truth(generated):
    rng = np.random.default_rng(3)
    angles = rng.uniform(-0.8, 0.8, size=len(generated))
    augs = [Augmentation(rotation=float(a), scale=1.1, shift=(0.03, -0.02)) for a in angles]
    med = _median_error_deg(generated, lambda i: augs[i], lambda r, a: augment_rotation(r.rotation(), a))
    assert med < 3.0
    assert all(np.allclose(augment_rotation(r.rotation(), augs[i]), rot_z(angles[i]) @ r.rotation())
               for i, r in enumerate(generated))
    # The opposite sign would be wrong by about twice the angle: the check above can fail.
    wrong = _median_error_deg(generated, lambda i: augs[i], lambda r, a: rot_z(-a.rotation) @ r.rotation())
    assert wrong > 20.0


def test_flipped_sample_decodes_to_mirrored_viewpoint(generated, fixture_records):
    for records in (generated, fixture_records):
        errors = []
        for rec in records:
            target, _ = _targets(rec, Augmentation(flip=True))
            rotation = estimate_rotation(target)
            vp = rec.viewpoint
            mirrored = rotation_from_viewpoint(*flip_viewpoint(vp.azimuth, vp.elevation, vp.theta))
            np.testing.assert_allclose(augment_rotation(rec.rotation(), Augmentation(flip=True)), mirrored,
                                       atol=1e-12)
            errors.append(rotation_error(rotation, mirrored))
            a, e, t = viewpoint_from_rotation(rotation)
            if errors[-1] < np.radians(3) and abs(vp.elevation) < 1.2:
                assert np.cos(a + vp.azimuth) > 0.99 and abs(e - vp.elevation) < 0.06 and abs(t + vp.theta) < 0.1
        assert np.degrees(np.median(errors)) < 3.0


def test_combined_augmentation_decodes(generated):
    rng = np.random.default_rng(5)
    augs = [Augmentation(scale=float(rng.uniform(0.8, 1.2)), shift=tuple(rng.uniform(-0.08, 0.08, 2)),
                         rotation=float(rng.uniform(-0.6, 0.6)), flip=bool(rng.uniform() < 0.5))
            for _ in generated]
    med = _median_error_deg(generated, lambda i: augs[i], lambda r, a: augment_rotation(r.rotation(), a))
    assert med < 3.0


def test_target_channels_and_masks():
    transform = CropTransform(center=(100.0, 100.0), side=128.0, size=256)
    xy = np.array([[100.0, 100.0], [70.0, 120.0], [110.0, 80.0], [400.0, 100.0]])
    visible = np.array([True, True, False, True])  # the last one lies outside the crop
    canonical = np.array([[0.1, 0.2, 0.3], [-0.4, 0.0, 0.5], [0.3, 0.3, 0.3], [0.0, 0.0, 0.0]])
    depth_px = np.array([12.8, -6.4, 1.0, 3.0])
    target, mask = make_targets(xy, visible, canonical, depth_px, transform, CONFIG)
    assert target.shape == mask.shape == (5, 64, 64) and target.dtype == mask.dtype == np.float32
    cells = np.rint(crop_to_grid(transform.image_to_crop(xy), 256, 64)).astype(int)
    for i in (0, 1):
        col, row = cells[i]
        assert target[0, row, col] == pytest.approx(1.0)
        assert target[0, row, col + 1] == pytest.approx(np.exp(-1 / (2 * CONFIG.sigma**2)), rel=1e-6)
        np.testing.assert_allclose(target[1:4, row, col], canonical[i], rtol=1e-6)
        assert target[4, row, col] == pytest.approx(depth_px[i] / 128.0)
    col, row = cells[2]
    assert target[0, row, col] < 0.5 and mask[1, row, col] == 0.0  # invisible: not drawn, not written
    assert np.all(mask[0] == 1.0)
    assert mask[1:].sum() == 2 * 4 and np.all(target[1:][mask[1:] == 0] == 0)
    assert len(decode(target, 0.05)) == 2
    _, no_depth = make_targets(xy, visible, canonical, depth_px, transform, CONFIG, depth_valid=False)
    assert no_depth[4].sum() == 0 and no_depth[1].sum() == 2


def test_shared_cell_keeps_the_keypoint_nearest_the_camera():
    crop_xy = np.array([[128.0, 128.0], [129.0, 128.5]])
    target, _ = render_targets(crop_xy, [True, True], [[0.1, 0, 0], [0.2, 0, 0]], [0.3, -0.1], CONFIG)
    row, col = np.unravel_index(np.argmax(target[0]), target[0].shape)
    assert target[1, row, col] == pytest.approx(0.1) and target[4, row, col] == pytest.approx(0.3)


def test_gaussian_heatmap_is_max_of_unit_peaks():
    heat = gaussian_heatmap(np.array([[10.0, 10.0], [12.0, 10.0]]), 32, 1.0)
    assert heat[10, 10] == heat[10, 12] == 1.0
    assert heat[10, 11] == pytest.approx(np.exp(-0.5))  # max, not sum
    assert gaussian_heatmap(np.zeros((0, 2)), 8, 1.0).sum() == 0


def test_config_and_size_errors():
    with pytest.raises(ValueError, match="multiple"):
        TargetConfig(input_size=100, output_size=64)
    with pytest.raises(ValueError, match="sigma"):
        TargetConfig(sigma=0.0)
    with pytest.raises(ValueError, match="input_size"):
        make_targets(np.zeros((1, 2)), [True], np.zeros((1, 3)), [0.0],
                     CropTransform((0.0, 0.0), 10.0, 128), CONFIG)


def test_left_right_name_swap():
    assert swap_left_right("leg_front_left") == "leg_front_right"
    assert swap_left_right("upper_right_windshield") == "upper_left_windshield"
    assert swap_left_right("mouth") == "mouth" and swap_left_right("leftover") == "leftover"
    names = ("left_wing", "tail", "right_wing", "left_elevator")
    assert left_right_permutation(names).tolist() == [2, 1, 0, 3]
