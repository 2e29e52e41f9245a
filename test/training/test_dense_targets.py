"""Dense surface targets (generator --dense, dataset dense=...) and the 3 x 3 neighbourhood decode (issue 13)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from starmap_ros.core.crop import crop_transform_for_box, grid_to_crop
from starmap_ros.core.geometry import rotation_error
from training.dataset import StarMapDataset
from training.dense_targets import DenseConfig
from training.records import read_records
from training.synthetic.generate import GenerateConfig, generate_dataset
from training.targets import TargetConfig

TARGETS = TargetConfig(input_size=128, output_size=32, sigma=1.0)
COUNTS = dict(train=11, val=0, test=0, novel=0)


@pytest.fixture(scope="module")
def dense_cache(tmp_path_factory):
    out = tmp_path_factory.mktemp("dense")
    generate_dataset(out, GenerateConfig(**COUNTS, size=128, dense=True, template_instances=1), workers=0,
                     progress=False)
    return out, read_records(str(out / "train.jsonl"))


def test_default_generator_writes_no_depth_and_keeps_its_manifest(tmp_path):
    manifest = generate_dataset(tmp_path, GenerateConfig(train=2, val=0, test=0, novel=0, size=64,
                                                         template_instances=1), workers=0, progress=False)
    assert "dense" not in manifest["config"]
    assert not list((tmp_path / "images" / "train").glob("*_depth.png"))
    record = read_records(str(tmp_path / "train.jsonl"))[0]
    assert "depth_image" not in record.extra and "view_symmetry" in record.extra
    stored = json.loads((tmp_path / "manifest.json").read_text())
    assert stored["config"] == GenerateConfig(train=2, val=0, test=0, novel=0, size=64, template_instances=1).to_json()


def _kabsch(canonical, view):
    """The rotation R minimising |R (p - mean p) - (v - mean v)| over point pairs (M, 3)."""
    p, v = canonical - canonical.mean(axis=0), view - view.mean(axis=0)
    u, _, vt = np.linalg.svd(v.T @ p)
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def test_dense_targets_decode_back_to_the_ground_truth_rotation(dense_cache):
    """Every surface cell of the target, lifted through the record's pinhole camera with its depth channel, fits
    the label's rotation to the canonical channels: median <= 1 degree (the weak-perspective keypoint solver's
    own model error is not part of this check)."""
    root, records = dense_cache
    dataset = StarMapDataset(records, root, TARGETS, dense=DenseConfig())
    errors = []
    for i, record in enumerate(records):
        item = dataset[i]
        target, mask = item["target"].numpy().astype(np.float64), item["mask"].numpy()
        rows, cols = np.nonzero(mask[1] == 1.0)
        assert len(rows) > 30  # many more supervised cells than keypoints
        transform = crop_transform_for_box(record.box, 128, TARGETS.crop_scale, image_shape=(128, 128))
        image_xy = transform.crop_to_image(grid_to_crop(np.stack([cols, rows], axis=1).astype(float), 128, 32))
        vp = record.viewpoint
        relative_z = target[4, rows, cols] * transform.side * vp.distance / vp.focal  # (R p)_z
        rays = np.linalg.solve(np.asarray(record.intrinsics), np.c_[image_xy, np.ones(len(rows))].T)
        view = (np.diag([1.0, -1.0, -1.0]) @ (rays * (vp.distance - relative_z))).T
        rotation = _kabsch(target[1:4, rows, cols].T, view)
        errors.append(np.degrees(rotation_error(rotation, item["rotation"].double().numpy())))
    assert np.median(errors) <= 1.0, errors


def test_dense_needs_depth_images(dense_cache, tmp_path):
    root, records = dense_cache
    with pytest.raises(ValueError, match="keypoint_weight"):
        DenseConfig(0.5)
    bare = [type(r)(**{**r.__dict__, "extra": {}}) for r in records[:1]]
    with pytest.raises(ValueError, match="--dense"):
        StarMapDataset(bare, root, TARGETS, dense=DenseConfig())[0]
