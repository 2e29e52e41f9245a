"""The object crop: a square around a detection box, its affine maps, and the output-grid mapping.

Pixel conventions (DESIGN.md): 0-based, x = column (right), y = row (down), pixel centres at integers.
A crop of side ``side`` image pixels centred at ``center`` is resampled to ``size`` x ``size`` crop pixels,
optionally rotated in the image plane by ``rotation`` radians (counter-clockwise as seen in the image; used by
training augmentation, 0 at run time): the crop's content then appears turned counter-clockwise by that angle,
which in the view frame (x right, y up, z toward the camera) is ``R_crop = rot_z(rotation) @ R`` and adds
``rotation`` to the in-plane angle theta. The network's output grid has ``grid_size`` cells per side, and
``g = (p + 0.5) * grid_size / size - 0.5`` maps a crop pixel p to grid coordinates, so pixel centres align.

``CropMap`` is what the pipeline and training need from a crop; ``CropTransform`` (this affine crop) and
``perspective.PerspectiveCropTransform`` (the perspective-correct crop through a virtual camera) both provide it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Protocol

import cv2
import numpy as np

from starmap_ros.core.boxes import clip_to_image, validate_box

DEFAULT_CROP_SCALE = 1.5


class CropMap(Protocol):
    """A crop of an image: center (x, y) image px, side (px of the camera it is cut in), size (crop px),
    in-plane rotation (radians), the point maps, the grid map and the warp; ``virtual_rotation`` is the
    virtual camera's R_v (3, 3, real -> virtual optical frame) or None for a crop along the real camera."""

    center: tuple[float, float]
    side: float
    size: int
    rotation: float

    @property
    def virtual_rotation(self) -> np.ndarray | None: ...

    def image_to_crop(self, points) -> np.ndarray: ...

    def crop_to_image(self, points) -> np.ndarray: ...

    def grid_to_image(self, points, grid_size: int) -> np.ndarray: ...

    def warp(self, image: np.ndarray, border_value=0, out: np.ndarray | None = None) -> np.ndarray: ...


@dataclass(frozen=True)
class CropTransform:
    """Square crop: image pixels -> crop pixels. center (x, y) and side in image px, size in crop px."""

    center: tuple[float, float]
    side: float
    size: int
    rotation: float = 0.0
    virtual_rotation: ClassVar[None] = None  # an affine crop looks along the real camera (CropMap)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.side) and self.side > 0):
            raise ValueError(f"CropTransform: side must be a positive number of pixels, got {self.side}")
        if int(self.size) <= 0:
            raise ValueError(f"CropTransform: size must be a positive integer, got {self.size}")
        if not all(np.isfinite(self.center)):
            raise ValueError(f"CropTransform: center must be finite, got {self.center}")

    @property
    def pixels_per_image_pixel(self) -> float:
        """Crop pixels per image pixel (the resampling factor)."""
        return self.size / self.side

    def matrix(self) -> np.ndarray:
        """(2, 3) affine image px -> crop px, for ``cv2.warpAffine``."""
        k = self.pixels_per_image_pixel
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        # Image y points down, so a counter-clockwise turn on screen is a clockwise one in (x, y) maths.
        rot = np.array([[c, -s], [s, c]]).T
        half = (self.size - 1) / 2.0
        linear = k * rot
        offset = np.array([half, half]) - linear @ np.asarray(self.center, dtype=np.float64)
        return np.hstack([linear, offset[:, None]])

    def inverse_matrix(self) -> np.ndarray:
        """(2, 3) affine crop px -> image px."""
        return cv2.invertAffineTransform(self.matrix())

    def image_to_crop(self, points) -> np.ndarray:
        """Map (N, 2) image pixels to crop pixels."""
        return _apply_affine(self.matrix(), points)

    def crop_to_image(self, points) -> np.ndarray:
        """Map (N, 2) crop pixels to image pixels."""
        return _apply_affine(self.inverse_matrix(), points)

    def grid_to_image(self, points, grid_size: int) -> np.ndarray:
        """Map (N, 2) output-grid coordinates (x = column, y = row) to image pixels."""
        return self.crop_to_image(grid_to_crop(points, self.size, grid_size))

    def warp(self, image: np.ndarray, border_value=0, out: np.ndarray | None = None) -> np.ndarray:
        """The crop of ``image`` (``warp_crop``)."""
        return warp_crop(image, self, border_value, out)


def _apply_affine(matrix: np.ndarray, points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return pts @ matrix[:, :2].T + matrix[:, 2]


def crop_to_grid(points, input_size: int, grid_size: int) -> np.ndarray:
    """Crop pixels (N, 2) -> output-grid coordinates, pixel centres aligned."""
    pts = np.asarray(points, dtype=np.float64)
    return (pts + 0.5) * (grid_size / input_size) - 0.5


def grid_to_crop(points, input_size: int, grid_size: int) -> np.ndarray:
    """Output-grid coordinates (N, 2) -> crop pixels, pixel centres aligned."""
    pts = np.asarray(points, dtype=np.float64)
    return (pts + 0.5) * (input_size / grid_size) - 0.5


def crop_transform_for_box(box, size: int, scale: float = DEFAULT_CROP_SCALE, image_shape=None,
                           rotation: float = 0.0) -> CropTransform:
    """The square crop of ``size`` px around a box (x_min, y_min, x_max, y_max) in image px.

    The side is ``scale * max(w, h)``. With ``image_shape`` (H, W, ...) the box is first clamped to the image so
    that a box reaching far outside the frame does not centre the crop off-image; the crop itself may still
    extend past the border (``warp_crop`` pads there).
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"crop scale must be positive, got {scale}")
    b = validate_box(box, image_shape)
    if image_shape is not None:
        b = clip_to_image(b, image_shape)
    center = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0)
    side = scale * max(b[2] - b[0], b[3] - b[1])
    return CropTransform(center=(float(center[0]), float(center[1])), side=float(side), size=int(size),
                         rotation=float(rotation))


def warp_crop(image: np.ndarray, transform: CropTransform, border_value=0, out: np.ndarray | None = None
              ) -> np.ndarray:
    """Resample the crop with one ``cv2.warpAffine`` (bilinear); outside the image is ``border_value``.

    image: (H, W, C) or (H, W) uint8. Returns (size, size, C). ``out`` may be a preallocated destination.
    Another CropMap (a perspective crop) is warped by its own ``warp``.
    """
    if not isinstance(transform, CropTransform):
        return transform.warp(image, border_value, out)
    size = int(transform.size)
    dst = out if out is not None else None
    result = cv2.warpAffine(image, transform.matrix(), (size, size), dst=dst, flags=cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
    if result.ndim == 2 and image.ndim == 3:
        result = result[:, :, None]
    return result
