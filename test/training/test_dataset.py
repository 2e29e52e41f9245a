"""StarMapDataset on the Pascal3D+ fixture: shapes, normalisation, determinism, augmentation consistency."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from starmap_ros.core.crop import crop_transform_for_box, warp_crop
from starmap_ros.core.geometry import rotation_error
from starmap_ros.core.viewpoint import estimate_rotation
from starmap_ros.runtime.model_spec import IMAGENET_MEAN, IMAGENET_STD
from test.training import pascal_fixtures as fx
from training.augment import Augmentation, AugmentConfig, apply_color, sample_augmentation
from training.dataset import StarMapDataset, load_rgb
from training.readers import read_pascal3d
from training.targets import TargetConfig

SMALL = TargetConfig(input_size=128, output_size=32, sigma=1.0)
NO_COLOUR = AugmentConfig(color_jitter=0.0, brightness_jitter=0.0, contrast_jitter=0.0)


@pytest.fixture(scope="module")
def fixture(tmp_path_factory):
    root = tmp_path_factory.mktemp("pascal3d")
    fx.write_pascal3d_fixture(root)
    return root, read_pascal3d(root, categories=("car", "chair"))


def test_item_shapes_and_normalisation(fixture):
    root, records = fixture
    item = StarMapDataset(records, root, SMALL)[0]
    assert item["image"].shape == (3, 128, 128) and item["image"].dtype == torch.float32
    assert item["target"].shape == item["mask"].shape == (5, 32, 32)
    assert item["rotation"].shape == (3, 3) and item["index"] == 0
    image = load_rgb(root / records[0].image_path)
    crop = warp_crop(image, crop_transform_for_box(records[0].box, 128, 1.5, image_shape=image.shape))
    manual = (crop / 255.0 - np.array(IMAGENET_MEAN)) / np.array(IMAGENET_STD)
    np.testing.assert_allclose(item["image"].numpy(), manual.transpose(2, 0, 1), atol=1e-5)


def test_images_are_rgb(fixture, tmp_path):
    import cv2

    path = tmp_path / "red.png"
    bgr = np.zeros((4, 4, 3), dtype=np.uint8)
    bgr[..., 2] = 255  # red in OpenCV's BGR order
    cv2.imwrite(str(path), bgr)
    assert load_rgb(path)[0, 0].tolist() == [255, 0, 0]


def test_augmentation_is_deterministic_per_seed_epoch_index(fixture):
    root, records = fixture
    ds = StarMapDataset(records, root, SMALL, AugmentConfig(), seed=3)
    first = ds[2]["image"]
    assert torch.equal(ds[2]["image"], first)
    ds.set_epoch(1)
    assert not torch.equal(ds[2]["image"], first)
    ds.set_epoch(0)
    assert torch.equal(ds[2]["image"], first)
    other = StarMapDataset(records, root, SMALL, AugmentConfig(), seed=4)
    assert not torch.equal(other[2]["image"], first)
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    assert sample_augmentation(AugmentConfig(), rng_a) == sample_augmentation(AugmentConfig(), rng_b)


def test_augmented_items_decode_to_their_rotation(fixture):
    root, records = fixture
    annotated = [r for r in records if r.extra["viewpoint_annotated"]]
    ds = StarMapDataset(annotated, root, TargetConfig(), AugmentConfig(rotation_prob=1.0, flip_prob=0.5), seed=0)
    errors, flips, turns = [], 0, 0
    for epoch in range(3):
        ds.set_epoch(epoch)
        for i in range(len(ds)):
            aug = ds.augmentation(i)
            flips += aug.flip
            turns += abs(aug.rotation) > 0.05
            item = ds[i]
            rotation = estimate_rotation(item["target"].numpy())
            errors.append(rotation_error(rotation, item["rotation"].numpy().astype(np.float64)))
    assert flips > 0 and turns > 0
    assert np.degrees(np.median(errors)) < 3.0


def test_flip_mirrors_the_crop(fixture):
    root, records = fixture
    plain = StarMapDataset(records, root, SMALL)
    flipping = StarMapDataset(records, root, SMALL, dataclasses.replace(
        NO_COLOUR, scale_jitter=0.0, shift_jitter=0.0, rotation_prob=0.0, flip_prob=1.0))
    a, b = plain[1], flipping[1]
    np.testing.assert_allclose(b["image"].numpy(), a["image"].numpy()[:, :, ::-1], atol=1e-6)
    flip = np.diag([-1.0, 1.0, 1.0])
    np.testing.assert_allclose(b["rotation"].numpy(), flip @ a["rotation"].numpy() @ flip, atol=1e-6)
    written = a["mask"][1].numpy() > 0
    np.testing.assert_allclose(b["target"][1].numpy()[:, ::-1][written], -a["target"][1].numpy()[written])


def test_unannotated_viewpoint_masks_depth(fixture):
    root, records = fixture
    index = next(i for i, r in enumerate(records) if not r.extra["viewpoint_annotated"])
    item = StarMapDataset(records, root, SMALL)[index]
    assert item["viewpoint_valid"] is False
    assert item["mask"][1].sum() > 0 and item["mask"][4].sum() == 0


def test_data_loader_batches(fixture):
    root, records = fixture
    loader = DataLoader(StarMapDataset(records, root, SMALL, AugmentConfig()), batch_size=3)
    batch = next(iter(loader))
    assert batch["image"].shape == (3, 3, 128, 128) and batch["target"].shape == (3, 5, 32, 32)
    assert batch["viewpoint_valid"].dtype == torch.bool and batch["index"].tolist() == [0, 1, 2]


def test_colour_jitter_and_config_checks():
    crop = np.full((8, 8, 3), 100, dtype=np.uint8)
    assert apply_color(crop, Augmentation()) is crop
    brighter = apply_color(crop, Augmentation(gains=(1.2, 1.0, 0.8)))
    assert brighter[0, 0].tolist() == [120, 100, 80]
    with pytest.raises(ValueError, match="probability"):
        AugmentConfig(flip_prob=1.5)
    with pytest.raises(ValueError, match="scale_jitter"):
        AugmentConfig(scale_jitter=-0.1)


def test_missing_image_is_a_clear_error(fixture, tmp_path):
    _, records = fixture
    with pytest.raises(FileNotFoundError, match="check the dataset root"):
        StarMapDataset(records, tmp_path, SMALL)[0]
    with pytest.raises(IndexError):
        StarMapDataset(records, tmp_path, SMALL)[len(records)]
