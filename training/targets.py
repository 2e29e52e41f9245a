"""StarMap training targets on the output grid (numpy only).

For a crop (``starmap_ros.core.crop.CropTransform``, input ``S`` px, output grid ``G`` cells) the target is a
(5, G, G) float32 map in the decoder's channel order (``starmap_ros.runtime.model_spec.CHANNELS``):

- channel 0: one Gaussian (peak exactly 1, ``sigma`` in grid cells) per *visible* keypoint whose rounded
  grid cell lies inside the grid, centred on that cell; overlapping Gaussians combine by maximum. Centring
  on the rounded cell (as the original Hourglass/StarMap code does) puts the peak on the very cell where
  channels 1-4 are written, so decoding the target reads back its own values;
- channels 1-3: the keypoint's canonical xyz, written at that cell;
- channel 4: its depth relative to the object in crop-side units, ``keypoint_depth_px / side`` (side = the
  crop's side in image px), positive toward the camera, written at that cell.

The mask is 1 everywhere for channel 0 and 1 at the written cells for channels 1-4 (channel 4 stays 0 when
the record's depth is unknown, e.g. an unannotated Pascal3D+ viewpoint). When two visible keypoints fall on
one cell, the one nearest the camera (largest depth) is written: it is the one that is seen there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starmap_ros.core.crop import CropTransform, crop_to_grid

from .augment import flip_canonical, flip_crop_points


@dataclass(frozen=True)
class TargetConfig:
    """Sizes in pixels: input crop ``input_size``, output grid ``output_size``; sigma in grid cells."""

    input_size: int = 256
    output_size: int = 64
    sigma: float = 1.75
    crop_scale: float = 1.5

    def __post_init__(self) -> None:
        if self.input_size <= 0 or self.output_size <= 0 or self.input_size % self.output_size:
            raise ValueError(f"TargetConfig: input_size {self.input_size} must be a positive multiple of "
                             f"output_size {self.output_size}")
        if not self.sigma > 0:
            raise ValueError(f"TargetConfig: sigma must be positive (grid cells), got {self.sigma}")
        if not self.crop_scale > 0:
            raise ValueError(f"TargetConfig: crop_scale must be positive, got {self.crop_scale}")


def gaussian_heatmap(cells: np.ndarray, grid_size: int, sigma: float) -> np.ndarray:
    """(G, G) float32: the maximum over Gaussians of peak 1 centred on integer cells (N, 2) (x = col, y = row)."""
    if len(cells) == 0:
        return np.zeros((grid_size, grid_size), dtype=np.float32)
    axis = np.arange(grid_size, dtype=np.float64)
    gx = np.exp(-((axis[None, :] - cells[:, 0:1]) ** 2) / (2 * sigma**2))  # (N, G) along columns
    gy = np.exp(-((axis[None, :] - cells[:, 1:2]) ** 2) / (2 * sigma**2))  # (N, G) along rows
    return np.max(gy[:, :, None] * gx[:, None, :], axis=0).astype(np.float32)


def render_targets(crop_xy, visible, canview, depth, config: TargetConfig, depth_valid: bool = True
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Target and mask (5, G, G) float32 from crop-space keypoints.

    crop_xy (K, 2) crop pixels; visible (K,) bool; canview (K, 3) canonical units; depth (K,) crop-side units.
    """
    xy = np.asarray(crop_xy, dtype=np.float64).reshape(-1, 2)
    k = xy.shape[0]
    canview = np.asarray(canview, dtype=np.float64).reshape(k, 3)
    depth = np.asarray(depth, dtype=np.float64).reshape(k)
    visible = np.asarray(visible, dtype=bool).reshape(k)
    g = config.output_size
    target = np.zeros((5, g, g), dtype=np.float32)
    mask = np.zeros((5, g, g), dtype=np.float32)
    mask[0] = 1.0
    finite = np.all(np.isfinite(xy), axis=1)
    cells = np.zeros((k, 2), dtype=np.int64)
    cells[finite] = np.rint(crop_to_grid(xy[finite], config.input_size, g)).astype(np.int64)
    inside = finite & visible & np.all((cells >= 0) & (cells < g), axis=1)
    target[0] = gaussian_heatmap(cells[inside].astype(np.float64), g, config.sigma)
    # Nearest to the camera last, so it wins a shared cell.
    order = [i for i in np.argsort(depth, kind="stable") if inside[i]]
    for i in order:
        col, row = cells[i]
        target[1:4, row, col] = canview[i]
        target[4, row, col] = depth[i] if depth_valid else 0.0
        mask[1:4, row, col] = 1.0
        mask[4, row, col] = 1.0 if depth_valid else 0.0
    return target, mask


def crop_keypoints(xy_image, canonical, depth_px, transform: CropTransform, flip: bool = False
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Image-space keypoints -> (crop px (K, 2), canview (K, 3), depth in crop-side units (K,)).

    With ``flip`` the crop is mirrored left-right after warping: x -> size - 1 - x, canview x negated.
    """
    crop_xy = transform.image_to_crop(np.asarray(xy_image, dtype=np.float64).reshape(-1, 2))
    canview = np.asarray(canonical, dtype=np.float64).reshape(-1, 3)
    depth = np.asarray(depth_px, dtype=np.float64).reshape(-1) / transform.side
    if flip:
        crop_xy = flip_crop_points(crop_xy, transform.size)
        canview = flip_canonical(canview)
    return crop_xy, canview, depth


def make_targets(xy_image, visible, canonical, depth_px, transform: CropTransform, config: TargetConfig,
                 flip: bool = False, depth_valid: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Target and mask (5, G, G) float32 for one object (the arrays of ``SampleRecord.arrays()``).

    xy_image (K, 2) image px; visible (K,); canonical (K, 3); depth_px (K,) image px (positive toward the
    camera); ``transform`` the (possibly augmented) crop, whose size must be ``config.input_size``.
    """
    if transform.size != config.input_size:
        raise ValueError(f"make_targets: crop size {transform.size} differs from TargetConfig.input_size "
                         f"{config.input_size}")
    crop_xy, canview, depth = crop_keypoints(xy_image, canonical, depth_px, transform, flip)
    return render_targets(crop_xy, visible, canview, depth, config, depth_valid)
