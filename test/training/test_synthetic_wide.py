"""Wide-camera synthetic scenes: off-centre objects labelled in the perspective crop's virtual camera, the
records' intrinsics, the real camera's rotation back through R_v, the dataset's perspective crop, and the
default generator left as it was."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from starmap_ros.core.geometry import rotation_error
from starmap_ros.core.perspective import (
    VIEW_FLIP,
    PerspectiveCropTransform,
    perspective_crop_for_box,
    virtual_camera_rotation,
)
from starmap_ros.core.viewpoint import estimate_rotation
from training.augment import AugmentConfig, augment_rotation
from training.dataset import StarMapDataset, crop_labels
from training.records import read_records
from training.synthetic.generate import GenerateConfig, build_parser, generate_dataset
from training.synthetic.renderer import Camera
from training.synthetic.scene import SampleConfig, generate_sample
from training.synthetic.wide import WideCameraConfig
from training.targets import TargetConfig

WIDE = SampleConfig(wide=WideCameraConfig(fov_deg=(40.0, 100.0), offset=0.9))
SIZE = 160
CATEGORIES = ("car", "chair", "sofa", "bus", "diningtable", "tvmonitor")


@pytest.fixture(scope="module")
def samples():
    rng = np.random.default_rng(11)
    return [generate_sample(CATEGORIES[i % len(CATEGORIES)], rng, SIZE, WIDE) for i in range(12)]


def _camera(record) -> Camera:
    k = np.asarray(record.intrinsics)
    return Camera(SIZE, SIZE, k[0, 0], k[0, 2], k[1, 2])


def test_records_carry_wide_intrinsics_and_off_centre_boxes(samples):
    fovs, offsets = [], []
    for _, record in samples:
        k = np.asarray(record.intrinsics)
        fov = np.rad2deg(2 * np.arctan(SIZE / 2 / k[0, 0]))
        assert 40.0 - 1e-6 <= fov <= 100.0 + 1e-6 and k[0, 0] == k[1, 1]
        assert record.perspective_crop and record.extra["horizontal_fov_deg"] == pytest.approx(fov, abs=1e-3)
        intrinsics = record.camera_intrinsics()
        assert intrinsics.image_size == (SIZE, SIZE) and not intrinsics.has_distortion
        x0, y0, x1, y1 = record.box
        offsets.append(np.hypot((x0 + x1) / 2 - k[0, 2], (y0 + y1) / 2 - k[1, 2]) / (SIZE / 2))
        fovs.append(fov)
    assert np.ptp(fovs) > 20  # the field of view varies
    assert max(offsets) > 0.4 and np.median(offsets) > 0.15  # objects sit away from the image centre


def test_virtual_rotation_maps_the_label_back_to_the_rendered_camera(samples):
    for _, record in samples:
        k = np.asarray(record.intrinsics)
        x0, y0, x1, y1 = record.box
        r_v = record.virtual_rotation()
        np.testing.assert_allclose(r_v, virtual_camera_rotation(k, ((x0 + x1) / 2, (y0 + y1) / 2)), atol=1e-12)
        # the real-camera rotation R_real = D R_v^T D R_label reprojects the keypoints where they were drawn
        real = record.camera_rotation()
        translation = np.asarray(record.extra["translation"])
        canonical = record.arrays()["canonical"]
        uv, _ = _camera(record).project(canonical @ real.T + translation)
        np.testing.assert_allclose(uv, record.arrays()["xy"], atol=2e-3)
        # the label is the rotation seen from the virtual camera, not the real one (objects are off-centre)
        assert rotation_error(record.rotation(), real) > 1e-3
        # depth labels: the keypoints' z in the virtual view frame relative to the centre, in pixels
        virtual_points = (VIEW_FLIP @ r_v @ VIEW_FLIP @ (canonical @ real.T + translation).T).T
        centre = VIEW_FLIP @ r_v @ VIEW_FLIP @ translation
        expected = (virtual_points[:, 2] - centre[2]) * k[0, 0] / -centre[2]
        np.testing.assert_allclose(record.arrays()["depth_px"], expected, atol=2e-3)
        assert record.viewpoint.distance == pytest.approx(-centre[2])


def test_default_config_is_unchanged_and_wide_needs_the_flag():
    plain = GenerateConfig(train=1, val=0, test=0, novel=0)
    assert plain.sample_config() is None
    assert not any(key.startswith("wide") for key in plain.to_json())
    wide = GenerateConfig(train=1, val=0, test=0, novel=0, wide_fov_deg=(40.0, 100.0))
    stored = wide.to_json()
    assert stored["wide_fov_deg"] == [40.0, 100.0] and json.loads(json.dumps(stored)) == stored
    assert wide.sample_config().wide == WideCameraConfig()
    with pytest.raises(ValueError, match="fov_deg"):
        GenerateConfig(wide_fov_deg=(100.0, 40.0))
    with pytest.raises(ValueError, match="offset"):
        GenerateConfig(wide_fov_deg=(40.0, 100.0), wide_offset=1.5)
    args = build_parser().parse_args(["--wide-fov-deg", "50", "90", "--wide-span", "0.3", "0.4"])
    assert args.wide_fov_deg == [50.0, 90.0] and args.wide_span == [0.3, 0.4]
    assert build_parser().parse_args([]).wide_fov_deg is None


def test_default_samples_are_the_same_as_without_the_option():
    a = generate_sample("car", np.random.default_rng(5), 48)
    b = generate_sample("car", np.random.default_rng(5), 48, SampleConfig())
    c = generate_sample("car", np.random.default_rng(5), 48, WIDE)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1] and not a[1].perspective_crop
    assert c[1].perspective_crop and c[1].viewpoint != a[1].viewpoint


@pytest.fixture(scope="module")
def wide_cache(tmp_path_factory):
    out = tmp_path_factory.mktemp("wide") / "cache"
    config = GenerateConfig(train=6, val=0, test=0, novel=0, size=SIZE, seed=2, template_instances=4,
                            wide_fov_deg=(60.0, 100.0))
    generate_dataset(out, config, workers=0, chunk=3, progress=False)
    generate_dataset(out, config, workers=0, chunk=3, progress=False)  # reused: the stored config matches
    return out, read_records(str(out / "train.jsonl"))


def test_dataset_cuts_the_perspective_crop_of_the_label(wide_cache):
    root, records = wide_cache
    cfg = TargetConfig(input_size=128, output_size=32, sigma=1.0)
    ds = StarMapDataset(records, root, cfg)
    for index, record in enumerate(records):
        item = ds[index]
        np.testing.assert_allclose(item["rotation"].numpy(), record.rotation(), atol=1e-6)
        image = cv2.cvtColor(cv2.imread(str(root / record.image_path)), cv2.COLOR_BGR2RGB)
        transform = perspective_crop_for_box(record.box, 128, record.camera_intrinsics(), 1.5, image.shape)
        crop = transform.warp(image)
        expected = (crop / 255.0 - np.array(ds.spec.mean)) / np.array(ds.spec.std)
        np.testing.assert_allclose(item["image"].numpy(), expected.transpose(2, 0, 1), atol=1e-5)
        rotation, depth = crop_labels(record, transform)
        np.testing.assert_allclose(depth, record.arrays()["depth_px"], atol=1e-3)
        np.testing.assert_allclose(rotation, record.rotation(), atol=1e-9)


def test_augmented_perspective_items_decode_to_their_rotation(wide_cache):
    root, records = wide_cache
    ds = StarMapDataset(records, root, TargetConfig(), AugmentConfig(rotation_prob=1.0, flip_prob=0.5,
                                                                     shift_jitter=0.15), seed=1)
    errors, label_changes = [], []
    for epoch in range(3):
        ds.set_epoch(epoch)
        for i, record in enumerate(records):
            item = ds[i]
            errors.append(rotation_error(estimate_rotation(item["target"].numpy()),
                                         item["rotation"].numpy().astype(np.float64)))
            # the label is the virtual camera's of the shifted crop, not the record's turned in-plane
            unshifted = augment_rotation(record.rotation(), ds.augmentation(i))
            label_changes.append(rotation_error(unshifted, item["rotation"].numpy().astype(np.float64)))
    assert np.degrees(np.median(errors)) < 4.0, np.degrees(errors)
    assert np.degrees(np.median(label_changes)) > 1.0


def test_shifted_crop_relabels_the_rotation_for_its_own_ray(wide_cache):
    _, records = wide_cache
    record = records[0]
    camera = record.camera_intrinsics()
    x0, y0, x1, y1 = record.box
    centre = ((x0 + x1) / 2, (y0 + y1) / 2)
    moved = PerspectiveCropTransform(camera, (centre[0] + 25.0, centre[1] - 10.0), 80.0, 128)
    rotation, _ = crop_labels(record, moved)
    # the label follows the camera: the real rotation seen from the moved crop's virtual camera
    r_v = virtual_camera_rotation(camera, moved.center)
    np.testing.assert_allclose(VIEW_FLIP @ r_v.T @ VIEW_FLIP @ rotation, record.camera_rotation(), atol=1e-9)
    assert rotation_error(rotation, record.rotation()) > np.deg2rad(2.0)
