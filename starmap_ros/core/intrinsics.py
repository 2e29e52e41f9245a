"""Calibrated pinhole intrinsics (CameraInfo K, D, distortion model), validated, with named errors.

Pixels are 0-based, x = column (right), y = row (down). ``PinholeIntrinsics`` holds fx, fy, cx, cy (pixels)
and either no distortion or the 5 plumb_bob coefficients (k1, k2, p1, p2, k3: OpenCV's order and CameraInfo's
D). Every rejection is an ``IntrinsicsError`` (a ValueError) subclass with a short ``reason`` code, so that a
caller can count why it fell back to the affine crop: non-finite values, a focal length <= 0 (an uncalibrated
CameraInfo has K = 0), a malformed K, an unknown distortion model, wrong coefficients, or an image whose size
differs from the calibration's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

NO_DISTORTION_MODELS = ("", "none")
DISTORTION_MODELS = NO_DISTORTION_MODELS + ("plumb_bob",)
PLUMB_BOB_COEFFICIENTS = 5  # k1, k2, p1, p2, k3 (OpenCV's order, CameraInfo's D)
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)


class IntrinsicsError(ValueError):
    """Unusable camera intrinsics; ``reason`` is a short code for counting fallbacks."""

    reason = "bad_intrinsics"


class NonFiniteIntrinsicsError(IntrinsicsError):
    reason = "non_finite"


class FocalLengthError(IntrinsicsError):
    reason = "bad_focal_length"


class CameraMatrixError(IntrinsicsError):
    reason = "bad_camera_matrix"


class DistortionModelError(IntrinsicsError):
    reason = "unknown_distortion_model"


class DistortionCoefficientsError(IntrinsicsError):
    reason = "bad_distortion_coefficients"


class ImageSizeError(IntrinsicsError):
    reason = "size_mismatch"


@dataclass(frozen=True)
class PinholeIntrinsics:
    """A calibrated pinhole camera: focal lengths fx, fy and principal point cx, cy in pixels (0-based),
    ``distortion`` () for none or the 5 plumb_bob coefficients (k1, k2, p1, p2, k3), and optionally the
    ``image_size`` (width, height) in pixels the calibration is for. Invalid values raise an IntrinsicsError
    subclass naming the value."""

    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()
    image_size: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        values = (self.fx, self.fy, self.cx, self.cy, *self.distortion)
        if not all(np.isfinite(float(v)) for v in values):
            raise NonFiniteIntrinsicsError(f"camera intrinsics must be finite, got fx={self.fx} fy={self.fy} "
                                           f"cx={self.cx} cy={self.cy} D={self.distortion}")
        if not (self.fx > 0 and self.fy > 0):
            raise FocalLengthError(f"camera focal lengths must be > 0 pixels, got fx={self.fx} fy={self.fy} "
                                   "(an uncalibrated camera publishes K = 0: calibrate it or give no intrinsics)")
        if len(self.distortion) not in (0, PLUMB_BOB_COEFFICIENTS):
            raise DistortionCoefficientsError(f"plumb_bob distortion needs {PLUMB_BOB_COEFFICIENTS} coefficients "
                                              f"(k1, k2, p1, p2, k3), got {len(self.distortion)}")
        if self.image_size is not None and not (len(self.image_size) == 2 and min(self.image_size) >= 1):
            raise ImageSizeError(f"image_size must be (width, height) >= 1 pixel, got {self.image_size}")

    @classmethod
    def from_matrix(cls, camera_matrix, distortion=(), model: str = "none", image_size=None) -> PinholeIntrinsics:
        """From a 3 x 3 K (pixels, no skew), distortion coefficients D and the CameraInfo distortion model
        ("" / "none", or "plumb_bob" with 5 coefficients; all-zero coefficients count as none)."""
        k = np.asarray(camera_matrix, dtype=np.float64)
        if k.shape != (3, 3):
            raise CameraMatrixError(f"camera matrix K must be 3 x 3, got shape {k.shape}")
        if not np.all(np.isfinite(k)):
            raise NonFiniteIntrinsicsError(f"camera matrix K must be finite, got {k.tolist()}")
        if k[0, 1] != 0 or k[1, 0] != 0 or not np.allclose(k[2], (0.0, 0.0, 1.0)):
            raise CameraMatrixError(f"camera matrix K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], got "
                                    f"{k.tolist()}")
        model = str(model).strip().lower()
        if model not in DISTORTION_MODELS:
            raise DistortionModelError(f"distortion model {model!r} is not supported (use one of "
                                       f"{DISTORTION_MODELS}; rectify the image for other models)")
        d = np.asarray(distortion if distortion is not None else (), dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(d)):
            raise NonFiniteIntrinsicsError(f"distortion coefficients must be finite, got {d.tolist()}")
        if model in NO_DISTORTION_MODELS and np.any(d != 0):
            raise DistortionCoefficientsError(f"distortion model {model!r} with non-zero coefficients "
                                              f"{d.tolist()}: name the model (plumb_bob)")
        if model == "plumb_bob" and d.size != PLUMB_BOB_COEFFICIENTS:
            raise DistortionCoefficientsError(f"plumb_bob distortion needs {PLUMB_BOB_COEFFICIENTS} coefficients "
                                              f"(k1, k2, p1, p2, k3), got {d.size}")
        coefficients = tuple(float(v) for v in d) if np.any(d != 0) else ()
        size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), coefficients, size)

    @classmethod
    def from_horizontal_fov(cls, fov: float, width: int, height: int) -> PinholeIntrinsics:
        """An assumed distortion-free camera of horizontal field of view ``fov`` (radians, 0 < fov < pi),
        square pixels and the principal point at the image centre ((width - 1) / 2, (height - 1) / 2)."""
        if not (np.isfinite(fov) and 0 < fov < np.pi):
            raise FocalLengthError(f"horizontal field of view must be in (0, pi) radians, got {fov}")
        f = (width / 2.0) / np.tan(fov / 2.0)
        return cls(float(f), float(f), (width - 1) / 2.0, (height - 1) / 2.0, (), (int(width), int(height)))

    @property
    def has_distortion(self) -> bool:
        return bool(self.distortion)

    def matrix(self) -> np.ndarray:
        """K (3, 3), pixels."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def inverse_matrix(self) -> np.ndarray:
        """K^-1 (3, 3): pixels -> normalised image coordinates (rays at z = 1)."""
        return np.array([[1.0 / self.fx, 0.0, -self.cx / self.fx], [0.0, 1.0 / self.fy, -self.cy / self.fy],
                         [0.0, 0.0, 1.0]])

    def check_image_shape(self, image_shape) -> None:
        """Raise ImageSizeError when ``image_shape`` (H, W, ...) differs from the calibrated image_size."""
        if self.image_size is not None and tuple(self.image_size) != (int(image_shape[1]), int(image_shape[0])):
            raise ImageSizeError(f"camera intrinsics are for a {self.image_size[0]} x {self.image_size[1]} image "
                                 f"but the image is {image_shape[1]} x {image_shape[0]} (width x height)")

    def undistort_pixels(self, points) -> np.ndarray:
        """Raw image pixels (N, 2) -> undistorted pixels (N, 2) of the same K (identity without distortion)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion or len(pts) == 0:
            return pts.copy()
        k = self.matrix()
        out = cv2.undistortPoints(pts.reshape(-1, 1, 2), k, np.asarray(self.distortion), R=None, P=k,
                                  criteria=_UNDISTORT_CRITERIA)
        return out.reshape(-1, 2)

    @cached_property
    def max_undistorted_radius(self) -> float:
        """The normalised undistorted radius where the radial model folds back (its derivative reaches 0), or
        inf. Beyond it the polynomial maps rays back into the image: those rays are outside the calibration."""
        if not self.has_distortion:
            return float("inf")
        k1, k2, _, _, k3 = self.distortion
        r = np.linspace(0.0, 10.0, 20001)
        slope = 1.0 + 3 * k1 * r**2 + 5 * k2 * r**4 + 7 * k3 * r**6
        folded = np.nonzero(slope <= 0)[0]
        return float(r[folded[0]]) if len(folded) else float("inf")

    def distort_pixels(self, points) -> np.ndarray:
        """Undistorted pixels (N, 2) -> raw image pixels (N, 2) by the plumb_bob model (identity without);
        NaN for points beyond ``max_undistorted_radius``, which the model cannot place."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return pts.copy()
        return np.stack(self.distort_arrays(pts[:, 0], pts[:, 1]), axis=1)

    def distort_arrays(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``distort_pixels`` on coordinate arrays of any (equal) shape: undistorted (u, v) -> raw (u, v) px."""
        if not self.has_distortion:
            return u, v
        k1, k2, p1, p2, k3 = self.distortion
        x, y = (u - self.cx) / self.fx, (v - self.cy) / self.fy
        r2 = x * x + y * y
        beyond = ~(r2 < self.max_undistorted_radius**2)
        x, y = np.where(beyond, np.nan, x), np.where(beyond, np.nan, y)
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return xd * self.fx + self.cx, yd * self.fy + self.cy
