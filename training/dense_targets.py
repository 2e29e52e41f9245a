"""Dense surface supervision: CanView and depth targets on every visible surface cell of the object (issue 13).

The generator's ``--dense`` option stores, per sample, the object's optical depth map (``extra["depth_image"]``,
a uint16 PNG of optical z / ``extra["depth_scale"]`` canonical units, 0 where the object is not seen: background,
occluders, other bodies). For a crop, each output-grid cell centre is mapped to its image pixel (the flip undone
first), the depth read there (nearest pixel) and, where the object is seen, unprojected with the record's pinhole
``intrinsics`` into the real camera's optical frame, turned into the view frame (y, z negated) and mapped to the
canonical frame with the real pose: p = R_real^T (v - t), ``t = extra["translation"]``. Then, as for keypoints
(``training.targets``): the label fold's turn (p @ rot_z(phi)), a flip negates canonical x, and the depth channel
is (R p)_z x focal / distance / crop side with the crop camera's R (``crop_labels``).

Surface cells get mask 1 on channels 1-4; keypoint cells keep their own values and get ``keypoint_weight``; the
masked terms of ``training.losses`` are then weighted means.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from starmap_ros.core.crop import grid_to_crop
from training.records import SampleRecord

DEPTH_SCALE = 1000.0  # uint16 depth units per canonical unit (largest object side 1): 1e-3 resolution, <= 65.5
_VIEW_FROM_OPTICAL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class DenseConfig:
    """keypoint_weight: mask value of the keypoint cells (surface cells 1), >= 1."""

    keypoint_weight: float = 4.0

    def __post_init__(self) -> None:
        if not self.keypoint_weight >= 1.0:
            raise ValueError(f"DenseConfig.keypoint_weight must be >= 1, got {self.keypoint_weight}")


def encode_depth(object_depth: np.ndarray) -> np.ndarray:
    """(H, W) optical z (canonical units, inf where the object is not seen) -> uint16 (0 = not seen)."""
    z = np.asarray(object_depth, dtype=np.float64)
    seen = np.isfinite(z) & (z > 0)
    if seen.any() and z[seen].max() * DEPTH_SCALE > 65535:
        raise ValueError(f"object depth {z[seen].max():.2f} exceeds the uint16 range ({65535 / DEPTH_SCALE})")
    return np.where(seen, np.rint(np.where(seen, z, 0.0) * DEPTH_SCALE), 0).astype(np.uint16)


def load_depth(record: SampleRecord, root: Path) -> np.ndarray:
    """The record's object depth map (H, W) float64 optical z, 0 where the object is not seen."""
    name = record.extra.get("depth_image")
    if not name:
        raise ValueError(f"record {record.image_path!r} has no depth image: generate the cache with --dense")
    path = Path(name) if Path(name).is_absolute() else Path(root) / name
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise FileNotFoundError(f"cannot read depth image {path}; regenerate the cache with --dense")
    return raw.astype(np.float64) / float(record.extra.get("depth_scale", DEPTH_SCALE))


def surface_points(record: SampleRecord, depth: np.ndarray, image_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical points (M, 3) of the surface seen at image pixels (M, 2), and the mask (M,) of those on it."""
    h, w = depth.shape
    cols = np.rint(image_xy[:, 0]).astype(np.int64)
    rows = np.rint(image_xy[:, 1]).astype(np.int64)
    inside = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    z = np.zeros(len(image_xy))
    z[inside] = depth[rows[inside], cols[inside]]
    seen = z > 0
    k = np.asarray(record.intrinsics, dtype=np.float64)
    rays = np.linalg.solve(k, np.stack([image_xy[:, 0], image_xy[:, 1], np.ones(len(image_xy))]))  # (3, M)
    view = (_VIEW_FROM_OPTICAL @ (rays * z)).T  # (M, 3) view frame
    translation = np.asarray(record.extra["translation"], dtype=np.float64)
    canonical = (view - translation) @ record.camera_rotation()  # R^T (v - t) for row vectors
    return canonical, seen


def add_dense_targets(target: np.ndarray, mask: np.ndarray, record: SampleRecord, root: Path, transform,
                      rotation: np.ndarray, turn: np.ndarray, flip: bool, config, dense: DenseConfig,
                      depth_valid: bool = True) -> None:
    """Write the surface cells into ``target`` / ``mask`` (5, G, G) in place (module docstring).

    rotation (3, 3): the crop camera's (folded) label before in-plane rotation and flip; turn (3, 3): the fold's
    rot_z(phi) (identity without folding); config: the ``TargetConfig``; transform: the augmented crop.
    """
    g, size = config.output_size, config.input_size
    keypoint_cells = mask[1] > 0
    cells = np.stack(np.meshgrid(np.arange(g), np.arange(g), indexing="xy"), axis=-1).reshape(-1, 2).astype(float)
    crop_xy = grid_to_crop(cells, size, g)
    if flip:  # the crop was mirrored after warping: undo it to find the image pixel
        crop_xy[:, 0] = size - 1 - crop_xy[:, 0]
    canonical, seen = surface_points(record, load_depth(record, root), transform.crop_to_image(crop_xy))
    canonical = canonical @ turn
    depth = (canonical @ np.asarray(rotation, dtype=np.float64).T)[:, 2]
    depth *= record.viewpoint.focal / record.viewpoint.distance / transform.side
    if flip:
        canonical[:, 0] = -canonical[:, 0]
    surface = seen.reshape(g, g) & ~keypoint_cells
    target[1:4, surface] = canonical.reshape(g, g, 3)[surface].T
    mask[1:4, surface] = 1.0
    mask[1:4, keypoint_cells] = dense.keypoint_weight
    if depth_valid:
        target[4, surface] = depth.reshape(g, g)[surface]
        mask[4, surface] = 1.0
        mask[4, keypoint_cells] = dense.keypoint_weight
