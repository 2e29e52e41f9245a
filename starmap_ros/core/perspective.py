"""Perspective-correct crops: a virtual camera turned toward the box centre, its homography and frame change.

Frames (DESIGN.md "Perspective-correct crops"):

- real optical frame O (REP 103: x right, y down, z forward). An undistorted ("ideal") pixel (u, v) (0-based,
  u = column, v = row) lies on the ray ``K^-1 (u, v, 1)`` of O.
- virtual optical frame O_v: the same camera centre and the same intrinsics K, turned by ``R_v`` (real ->
  virtual: a point's coordinates are ``p_v = R_v @ p_o``) so that its z axis is the ray through the box centre.
  Its image is the homography ``K R_v K^-1`` of the real (undistorted) image, and there the box centre sits on
  the principal point: the virtual camera sees the object as if it were centred.
- view frames (x right, y up, z toward the camera) are ``D @ optical`` with ``D = diag(1, -1, -1)``, for both
  cameras; in view terms the turn is ``D R_v D``.

Orientations: the network answers in the virtual camera, so the object's orientation in the real camera is
``R_optical_real = R_v^T @ R_optical_virtual`` (``real_optical_rotation``), or in view terms
``R_view_real = D R_v^T D R_view_virtual`` (``real_view_rotation``). The object's position stays on the ray
through the box centre.

Which R_v: any turn about the virtual z axis would also point it at the box; this module takes the one that
keeps the virtual camera's x axis in the real camera's x-z plane (a pan about the real y axis, then a tilt
about the new x axis, as a pan-tilt head turns). A level real camera then gives level virtual cameras, so an
upright object stays upright in every crop and the in-plane angle the network sees keeps the distribution it
has for centred objects. The minimal rotation (about the axis z x ray) would add a roll that grows toward
the image corners (about 11 deg at 40 deg pan and 30 deg tilt) for no gain.

The crop: a square of ``side`` virtual-camera pixels centred on the principal point (cx, cy), resampled to
``size`` x ``size`` crop pixels (optionally turned in the crop plane by ``rotation`` radians, as
``crop.CropTransform``). With ``A_crop`` that affine map as a 3 x 3 matrix, the image -> crop homography is
``H = A_crop K R_v K^-1``. The side is ``scale`` x the box's larger side measured in the virtual camera (the
box corners mapped through ``K R_v K^-1``).

Distortion (CameraInfo ``plumb_bob``: k1, k2, p1, p2, k3): the homography acts on undistorted pixels.
``image_to_crop`` undistorts points first and ``crop_to_image`` distorts them after, and ``warp`` resamples
through the distortion model (``cv2.initUndistortRectifyMap`` + ``cv2.remap``); without distortion the warp is
one ``cv2.warpPerspective``. Rays past the point where the radial polynomial folds back map nowhere (border).
The camera model and its named errors live in ``core.intrinsics`` and are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from starmap_ros.core.boxes import clip_to_image, validate_box
from starmap_ros.core.crop import DEFAULT_CROP_SCALE, CropTransform, grid_to_crop
from starmap_ros.core.intrinsics import PinholeIntrinsics

VIEW_FLIP = np.diag([1.0, -1.0, -1.0])  # D: optical <-> view frame


def _as_intrinsics(camera) -> PinholeIntrinsics:
    return camera if isinstance(camera, PinholeIntrinsics) else PinholeIntrinsics.from_matrix(camera)


def virtual_camera_rotation(camera_matrix, point_px) -> np.ndarray:
    """R_v (3, 3), real -> virtual optical frame, turning the optical axis onto the ray through ``point_px``.

    camera_matrix: K (3, 3) or a PinholeIntrinsics; point_px: (x, y) undistorted image pixel. The virtual
    x axis stays in the real camera's x-z plane (pan, then tilt: see the module docstring). Always a proper
    rotation (det +1); the identity for the principal point.
    """
    camera = _as_intrinsics(camera_matrix)
    u, v = (float(c) for c in np.asarray(point_px, dtype=np.float64).reshape(2))
    if not (np.isfinite(u) and np.isfinite(v)):
        raise ValueError(f"virtual_camera_rotation: the pixel must be finite, got {point_px}")
    x, y = (u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy  # the ray K^-1 (u, v, 1)
    norm = np.sqrt(x * x + y * y + 1.0)
    zx, zy, zz = x / norm, y / norm, 1.0 / norm
    h = np.hypot(zz, zx)  # x axis = e_y x z (horizontal), never zero in front of the camera
    xx, xz = zz / h, -zx / h
    # rows: the virtual axes in real coordinates (x, y = z cross x, z), so that p_v = R_v p_o
    return np.array([[xx, 0.0, xz], [zy * xz, zz * xx - zx * xz, -zy * xx], [zx, zy, zz]])


def real_optical_rotation(rotation_optical_virtual, virtual_rotation) -> np.ndarray:
    """Object orientation (canonical -> real optical frame, 3 x 3) from the virtual camera's: R_v^T @ R."""
    return np.asarray(virtual_rotation, dtype=np.float64).T @ np.asarray(rotation_optical_virtual, np.float64)


def real_view_rotation(rotation_view_virtual, virtual_rotation) -> np.ndarray:
    """Canonical -> real view frame from canonical -> virtual view frame: D R_v^T D R (D = diag(1, -1, -1))."""
    r_v = np.asarray(virtual_rotation, dtype=np.float64)
    return VIEW_FLIP @ r_v.T @ VIEW_FLIP @ np.asarray(rotation_view_virtual, dtype=np.float64)


def virtual_view_rotation(rotation_view_real, virtual_rotation) -> np.ndarray:
    """Canonical -> virtual view frame from canonical -> real view frame: D R_v D R (what the crop shows)."""
    r_v = np.asarray(virtual_rotation, dtype=np.float64)
    return VIEW_FLIP @ r_v @ VIEW_FLIP @ np.asarray(rotation_view_real, dtype=np.float64)


def _apply_homography(matrix: np.ndarray, points) -> np.ndarray:
    """(N, 2) points through a 3 x 3 homography; points that land behind the camera (w <= 0) become NaN."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    h = np.hstack([pts, np.ones((len(pts), 1))]) @ matrix.T
    w = h[:, 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(w > 0, h[:, :2] / w, np.nan)


@dataclass(frozen=True)
class PerspectiveCropTransform:
    """Perspective crop: image pixels -> crop pixels through the virtual camera (module docstring).

    intrinsics: the real camera; center (x, y): the raw image pixel whose ray the virtual camera looks along
    (the box centre); side: the crop's side in virtual-camera pixels; size: crop pixels; rotation: in-plane
    turn of the crop in radians (counter-clockwise in the crop, as ``CropTransform``; 0 at run time). Plays the
    role of ``CropTransform`` (same fields and point / grid / warp methods) and adds ``virtual_rotation``.
    """

    intrinsics: PinholeIntrinsics
    center: tuple[float, float]
    side: float
    size: int
    rotation: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.side) and self.side > 0):
            raise ValueError(f"PerspectiveCropTransform: side must be a positive number of pixels, got {self.side}")
        if int(self.size) <= 0:
            raise ValueError(f"PerspectiveCropTransform: size must be a positive integer, got {self.size}")
        if not all(np.isfinite(self.center)):
            raise ValueError(f"PerspectiveCropTransform: center must be finite, got {self.center}")

    @property
    def pixels_per_image_pixel(self) -> float:
        """Crop pixels per virtual-camera pixel (the resampling factor at the crop centre)."""
        return self.size / self.side

    @cached_property
    def virtual_rotation(self) -> np.ndarray:
        """R_v (3, 3), real -> virtual optical frame, for the undistorted ``center``."""
        center = self.intrinsics.undistort_pixels([self.center])[0]
        return virtual_camera_rotation(self.intrinsics, center)

    @cached_property
    def crop_matrix(self) -> np.ndarray:
        """A_crop (3, 3): virtual-camera px -> crop px (the square around the principal point)."""
        affine = CropTransform((self.intrinsics.cx, self.intrinsics.cy), self.side, self.size, self.rotation)
        return np.vstack([affine.matrix(), [0.0, 0.0, 1.0]])

    @cached_property
    def _homography(self) -> np.ndarray:
        camera = self.intrinsics
        return self.crop_matrix @ camera.matrix() @ self.virtual_rotation @ camera.inverse_matrix()

    def homography(self) -> np.ndarray:
        """H (3, 3): undistorted image px -> crop px (``A_crop K R_v K^-1``)."""
        return self._homography.copy()

    def inverse_homography(self) -> np.ndarray:
        """H^-1 (3, 3): crop px -> undistorted image px."""
        return np.linalg.inv(self._homography)

    def image_to_crop(self, points) -> np.ndarray:
        """Map (N, 2) raw image pixels to crop pixels (NaN for points behind the virtual camera)."""
        return _apply_homography(self._homography, self.intrinsics.undistort_pixels(points))

    def crop_to_image(self, points) -> np.ndarray:
        """Map (N, 2) crop pixels to raw image pixels (NaN for rays behind the real camera)."""
        return self.intrinsics.distort_pixels(_apply_homography(self.inverse_homography(), points))

    def grid_to_image(self, points, grid_size: int) -> np.ndarray:
        """Map (N, 2) output-grid coordinates (x = column, y = row) to raw image pixels."""
        return self.crop_to_image(grid_to_crop(points, self.size, grid_size))

    def to_real_optical(self, rotation_optical_virtual) -> np.ndarray:
        """Orientation in the real optical frame from the virtual camera's (R_v^T R)."""
        return real_optical_rotation(rotation_optical_virtual, self.virtual_rotation)

    def to_virtual_view(self, rotation_view_real) -> np.ndarray:
        """Canonical -> virtual view frame (the rotation this crop shows) from canonical -> real view frame."""
        return virtual_view_rotation(rotation_view_real, self.virtual_rotation)

    def warp(self, image: np.ndarray, border_value=0, out: np.ndarray | None = None) -> np.ndarray:
        """The crop (size, size, C) of an (H, W, C) or (H, W) uint8 image; see ``warp_perspective_crop``."""
        return warp_perspective_crop(image, self, border_value, out)


def warp_perspective_crop(image: np.ndarray, transform: PerspectiveCropTransform, border_value=0,
                          out: np.ndarray | None = None) -> np.ndarray:
    """Resample the perspective crop (bilinear); outside the image is ``border_value``.

    image: (H, W, C) or (H, W) uint8. Returns (size, size, C) like ``crop.warp_crop``; ``out`` may be a
    preallocated destination. One ``cv2.warpPerspective`` without distortion, one ``cv2.remap`` through the
    distortion model with it.
    """
    size = int(transform.size)
    if transform.intrinsics.has_distortion:
        result = cv2.remap(image, _source_map(transform), None, cv2.INTER_LINEAR, dst=out,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
    else:
        result = cv2.warpPerspective(image, transform.homography(), (size, size), dst=out, flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT, borderValue=border_value)
    if result.ndim == 2 and image.ndim == 3:
        result = result[:, :, None]
    return result


def _source_map(transform: PerspectiveCropTransform) -> np.ndarray:
    """(size, size, 2) float32 raw image pixel of every crop pixel, for ``cv2.remap``.

    The crop is a camera with matrix A_crop K turned by R_v from the real one, so OpenCV's
    ``initUndistortRectifyMap`` builds the map in one call. It knows nothing of rays behind the camera or past
    the distortion model's fold; those can only occur inside the crop if they occur at one of its corners
    (the crop is a convex quad in the undistorted image, and the undistorted radius and the ray's forward
    component are largest / smallest at its vertices), and then ``_dense_source_map`` is used.
    """
    s = int(transform.size)
    corners = np.array([[0.0, 0.0], [s - 1.0, 0.0], [s - 1.0, s - 1.0], [0.0, s - 1.0]])
    if np.all(np.isfinite(transform.crop_to_image(corners))):
        intrinsics = transform.intrinsics
        k = intrinsics.matrix()
        map_xy, _ = cv2.initUndistortRectifyMap(k, np.asarray(intrinsics.distortion), transform.virtual_rotation,
                                                transform.crop_matrix @ k, (s, s), cv2.CV_32FC2)
        return map_xy
    return _dense_source_map(transform)


def _dense_source_map(transform: PerspectiveCropTransform) -> np.ndarray:
    """``_source_map`` by ``crop_to_image`` on the whole grid (broadcast rows and columns); far outside the
    image where no image pixel maps (behind the camera, past the fold)."""
    inv = transform.inverse_homography()
    cols = np.arange(transform.size, dtype=np.float64)[None, :]
    rows = np.arange(transform.size, dtype=np.float64)[:, None]
    w = inv[2, 0] * cols + inv[2, 1] * rows + inv[2, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.where(w > 0, w, np.nan)
        u = (inv[0, 0] * cols + inv[0, 1] * rows + inv[0, 2]) / w
        v = (inv[1, 0] * cols + inv[1, 1] * rows + inv[1, 2]) / w
    u, v = transform.intrinsics.distort_arrays(u, v)
    source = np.stack([u, v], axis=2)
    return np.where(np.isfinite(source), source, -1e6).astype(np.float32)


def perspective_crop_for_box(box, size: int, intrinsics: PinholeIntrinsics, scale: float = DEFAULT_CROP_SCALE,
                             image_shape=None, rotation: float = 0.0) -> PerspectiveCropTransform:
    """The perspective crop of ``size`` px around a box (x_min, y_min, x_max, y_max) in raw image px.

    The virtual camera looks along the ray through the box centre (undistorted first); the side is
    ``scale`` x the larger side of the box corners' bounding box in the virtual camera (virtual px). With
    ``image_shape`` (H, W, ...) the box is first clamped to the image (as ``crop.crop_transform_for_box``) and
    the shape is checked against ``intrinsics.image_size`` (ImageSizeError).
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"crop scale must be positive, got {scale}")
    b = validate_box(box, image_shape)
    if image_shape is not None:
        intrinsics.check_image_shape(image_shape)
        b = clip_to_image(b, image_shape)
    center = (float((b[0] + b[2]) / 2.0), float((b[1] + b[3]) / 2.0))
    points = intrinsics.undistort_pixels([center, [b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]])
    r_v = virtual_camera_rotation(intrinsics, points[0])
    virtual = _apply_homography(intrinsics.matrix() @ r_v @ intrinsics.inverse_matrix(), points[1:])
    if not np.all(np.isfinite(virtual)):
        raise ValueError(f"box {list(b)} reaches behind the virtual camera; it cannot be cropped in perspective")
    side = scale * float(np.ptp(virtual, axis=0).max())
    transform = PerspectiveCropTransform(intrinsics, center, side, int(size), float(rotation))
    transform.__dict__["virtual_rotation"] = r_v  # the cached_property's value, computed above already
    return transform
