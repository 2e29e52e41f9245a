"""The torch Dataset of StarMap training samples: crop, augment, normalise, and build targets.

Each item is one ``SampleRecord`` (one object): the image is read with OpenCV (BGR -> RGB), cropped around
the record's box with ``starmap_ros.core.crop`` (square, side ``crop_scale * max(w, h)``, one ``warpAffine``)
or, for records labelled in a perspective crop's virtual camera (``SampleRecord.perspective_crop``), with
``starmap_ros.core.perspective`` (the same crop the runtime cuts with intrinsics; the rotation and depth labels
are recomputed for the virtual camera of the augmented crop's centre),
optionally augmented (``training.augment``), normalised exactly as the runtime does
(``starmap_ros.runtime.model_spec.ModelSpec.normalize``) and paired with its targets (``training.targets``).
Augmentation is deterministic per (seed, epoch, index): call ``set_epoch`` at the start of every epoch.

Options (all off by default, which gives today's items): ``fold_symmetry`` folds the labels of symmetric views
(``training.symmetry_targets``); ``image_cache`` reads pre-decoded uint8 images (``training.cache_memmap``)
instead of decoding files; ``dense`` puts CanView and depth targets on every visible surface pixel
(``training.dense_targets``; needs a cache generated with ``--dense``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from starmap_ros.core.crop import CropMap, crop_transform_for_box, warp_crop
from starmap_ros.core.perspective import perspective_crop_for_box, virtual_view_rotation
from starmap_ros.runtime.model_spec import ModelSpec
from training.dense_targets import DenseConfig, add_dense_targets
from training.records import SampleRecord
from training.symmetry_targets import fold_labels, record_view_symmetry

from .augment import IDENTITY, AugmentConfig, apply_color, augment_rotation, augment_transform, sample_augmentation
from .targets import TargetConfig, make_targets


def load_rgb(path: Path) -> np.ndarray:
    """An image file as uint8 RGB (H, W, 3); FileNotFoundError naming the path when it cannot be read."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read image {path} (missing or not an image); check the dataset root")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def crop_labels(record: SampleRecord, transform: CropMap) -> tuple[np.ndarray, np.ndarray]:
    """The rotation (3, 3, canonical -> the crop camera's view frame, before in-plane rotation and flip) and the
    keypoint depths (K,) in image px that ``transform`` shows: the record's own for affine crops; for a
    perspective crop the virtual camera's of its centre (D R_v D R_real, and the keypoints' z in that view frame
    x focal / distance, the generator's rule), equal to the record's labels when the crop is not shifted."""
    if transform.virtual_rotation is None:
        return record.rotation(), record.arrays()["depth_px"]
    rotation = virtual_view_rotation(record.camera_rotation(), transform.virtual_rotation)
    canonical = record.arrays()["canonical"]
    depth = (canonical @ rotation.T)[:, 2] * record.viewpoint.focal / record.viewpoint.distance
    return rotation, depth


class StarMapDataset(Dataset):
    """Samples of ``records`` whose ``image_path`` is relative to ``root`` (or absolute).

    Items are dicts: image float32 (3, S, S) normalised; target, mask float32 (5, G, G); rotation float32
    (3, 3) ground truth canonical -> view frame after augmentation; viewpoint_valid bool (False where the
    record's viewpoint is unannotated: rotation and depth mean nothing there); index int; symmetry_order int
    (the view's effective symmetry: 1 none, k discrete, 0 continuous; for symmetry-aware figures); fold_order
    int (k for a discrete view when ``fold_symmetry``, else 1: the loss's per-object minimum).
    """

    def __init__(self, records: Sequence[SampleRecord], root: str | Path, target_config: TargetConfig,
                 augment_config: AugmentConfig | None = None, seed: int = 0, fold_symmetry: bool = False,
                 image_cache=None, dense: DenseConfig | None = None) -> None:
        self.fold_symmetry = bool(fold_symmetry)
        self.image_cache = image_cache
        self.dense = dense
        self.records = list(records)
        self.root = Path(root)
        self.target_config = target_config
        self.augment_config = augment_config
        self.seed = int(seed)
        self.epoch = 0
        self.spec = ModelSpec.for_model(target_config.input_size, target_config.output_size)

    def __len__(self) -> int:
        return len(self.records)

    def set_epoch(self, epoch: int) -> None:
        """Select the augmentation stream of an epoch (the same epoch always draws the same augmentations)."""
        self.epoch = int(epoch)

    def augmentation(self, index: int):
        """The augmentation of item ``index`` in the current epoch (identity without an AugmentConfig)."""
        if self.augment_config is None:
            return IDENTITY
        rng = np.random.default_rng((self.seed, self.epoch, int(index)))
        return sample_augmentation(self.augment_config, rng)

    def image_path(self, record: SampleRecord) -> Path:
        path = Path(record.image_path)
        return path if path.is_absolute() else self.root / path

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self.records):
            raise IndexError(f"StarMapDataset index {index} out of range 0..{len(self.records) - 1}")
        record = self.records[index]
        cfg = self.target_config
        cached = None if self.image_cache is None else self.image_cache.get(record.image_path)
        image = load_rgb(self.image_path(record)) if cached is None else cached
        aug = self.augmentation(index)
        if record.perspective_crop:
            base = perspective_crop_for_box(record.box, cfg.input_size, record.camera_intrinsics(), cfg.crop_scale,
                                            image_shape=image.shape)
        else:
            base = crop_transform_for_box(record.box, cfg.input_size, cfg.crop_scale, image_shape=image.shape)
        transform = augment_transform(base, aug)
        crop = warp_crop(image, transform)
        if aug.flip:
            crop = np.ascontiguousarray(crop[:, ::-1])
        crop = apply_color(crop, aug)
        arrays = record.arrays()
        viewpoint_valid = bool(record.extra.get("viewpoint_annotated", True))
        rotation, depth_px = crop_labels(record, transform)
        symmetry = record_view_symmetry(record)
        canonical, fold_order, turn = arrays["canonical"], 1, np.eye(3)
        if self.fold_symmetry:
            folded, canonical, fold_order = fold_labels(rotation, canonical, symmetry)
            turn, rotation = rotation.T @ folded, folded  # rot_z(phi): the canonical frame's turn
        target, mask = make_targets(arrays["xy"], arrays["visible"], canonical, depth_px,
                                    transform, cfg, flip=aug.flip, depth_valid=viewpoint_valid)
        if self.dense is not None:
            add_dense_targets(target, mask, record, self.root, transform, rotation, turn, aug.flip, cfg,
                              self.dense, depth_valid=viewpoint_valid)
        rotation = augment_rotation(rotation, aug)
        return {
            "image": torch.from_numpy(self.spec.normalize(crop[None])[0]),
            "target": torch.from_numpy(target),
            "mask": torch.from_numpy(mask),
            "rotation": torch.from_numpy(rotation.astype(np.float32)),
            "viewpoint_valid": viewpoint_valid,
            "index": int(index),
            "symmetry_order": int(symmetry.order),
            "fold_order": int(fold_order),
        }
