"""The camera of each frame: CameraInfo -> validated intrinsics, and which crop (perspective or affine) to use.

One place for the node and the bag tools (``starmap-bag run`` / ``tune`` read the bag's CameraInfo through
the same ``CameraSource``). A frame gets a ``FrameCamera``:

- ``intrinsics`` (``core.intrinsics.PinholeIntrinsics``, pixels) for the pipeline's perspective-correct crops
  (``StarMapPipeline.process(..., intrinsics=...)``), or None for the affine crop;
- ``camera`` (``result_messages.PinholeCamera``) for the pose position ray and the keypoints' x, y, z,
  ``calibrated`` only for a real CameraInfo (metric positions with ``object_sizes``);
- ``fallback``: the reason code when a CameraInfo was wanted but could not be used (counted by the caller as
  ``camera_info_fallback_<reason>``), with ``error`` the named error text.

Rules, in order: a valid CameraInfo whose size matches the image -> its intrinsics (distortion model
``plumb_bob``, ``none`` or empty = none; anything else is rejected). A CameraInfo that is bad (K zero or
not finite, unknown distortion model, size that differs from the image) -> the affine crop, counted
fallback. No CameraInfo (none subscribed, or none received yet: counted ``missing`` when one is
subscribed) -> ``assumed_hfov_deg`` > 0: perspective crops with an assumed distortion-free pinhole of that
horizontal field of view; 0: the affine crop, which is wrong by up to the angle between the optical axis and
the object's ray for objects away from the image centre (the node says so once).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starmap_ros.core.intrinsics import CameraMatrixError, FocalLengthError, IntrinsicsError, PinholeIntrinsics
from starmap_ros.ros.result_messages import PinholeCamera

MISSING = "missing"
FALLBACK_PREFIX = "camera_info_fallback_"
AFFINE_NOTE = ("no camera intrinsics (no camera_info and assumed_hfov_deg = 0): affine crops, so orientations "
               "of objects away from the image centre carry an error up to the angle between the optical axis "
               "and the object's ray; set use_camera_info true (or assumed_hfov_deg) for correct orientations")


def intrinsics_from_camera_info(msg, image_shape=None) -> PinholeIntrinsics:
    """A sensor_msgs/CameraInfo (rclpy or rosbags) as PinholeIntrinsics, checked.

    K must be a finite, positive-focal pinhole matrix; the distortion model plumb_bob (5 coefficients), none
    or "" (none); width x height, when both are set, must equal the image's (``image_shape`` (H, W, ...)).
    Raises an ``intrinsics.IntrinsicsError`` subclass (``reason``: the short code) naming the problem.
    """
    k = np.asarray(msg.k, dtype=np.float64).reshape(-1)
    if k.size != 9:
        raise CameraMatrixError(f"camera_info K must have 9 entries (row-major 3 x 3), got {k.size}")
    if np.all(np.isfinite(k)) and not (k[0] > 0 and k[4] > 0):  # K = 0: the driver has no calibration
        raise FocalLengthError(f"camera_info rejected: K {k.tolist()} has no positive focal lengths (an "
                               "uncalibrated camera): calibrate the camera or set use_camera_info false")
    width, height = int(msg.width), int(msg.height)
    size = (width, height) if width > 0 and height > 0 else None
    try:
        intrinsics = PinholeIntrinsics.from_matrix(k.reshape(3, 3), np.asarray(msg.d, dtype=np.float64),
                                                   str(msg.distortion_model), size)
    except IntrinsicsError as error:
        raise type(error)(f"camera_info rejected: {error}") from error
    if image_shape is not None:
        try:
            intrinsics.check_image_shape(image_shape)
        except IntrinsicsError as error:
            raise type(error)(f"camera_info rejected: {error} (is camera_info from this camera, at this "
                              f"resolution?)") from error
    return intrinsics


def pinhole_camera(intrinsics: PinholeIntrinsics, calibrated: bool) -> PinholeCamera:
    """The position camera (focal lengths and principal point, pixels) of some intrinsics."""
    return PinholeCamera(intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy, calibrated)


@dataclass(frozen=True)
class FrameCamera:
    """The camera of one frame (module docstring): intrinsics for the crop (None = affine), the position
    camera, and the fallback reason code and error text when a CameraInfo could not be used."""

    intrinsics: PinholeIntrinsics | None
    camera: PinholeCamera
    fallback: str | None = None
    error: str | None = None

    @property
    def perspective(self) -> bool:
        return self.intrinsics is not None


class CameraSource:
    """The latest CameraInfo (when ``use_camera_info``) and the assumed field of view, turned into the
    ``FrameCamera`` of each image. ``assumed_hfov_deg``: horizontal field of view in degrees, 0 = off.
    Not thread-safe by itself: ``update`` swaps one reference, ``for_image`` reads it once."""

    def __init__(self, use_camera_info: bool, assumed_hfov_deg: float = 0.0):
        if not (math.isfinite(assumed_hfov_deg) and 0.0 <= assumed_hfov_deg < 180.0):
            raise ValueError(f"assumed_hfov_deg must be in [0, 180) degrees (0 = off), got {assumed_hfov_deg}")
        self.use_camera_info = bool(use_camera_info)
        self.assumed_hfov_deg = float(assumed_hfov_deg)
        self._info = None

    def update(self, msg) -> None:
        """Keep the latest CameraInfo message (checked per image, against that image's size)."""
        self._info = msg

    def for_image(self, image_shape, assumed_hfov_deg: float | None = None) -> FrameCamera:
        """The FrameCamera of an image of shape (H, W, ...); ``assumed_hfov_deg`` overrides the source's
        (a run-time parameter change)."""
        hfov = self.assumed_hfov_deg if assumed_hfov_deg is None else float(assumed_hfov_deg)
        info = self._info
        fallback = error = None
        if info is not None:
            try:
                intrinsics = intrinsics_from_camera_info(info, image_shape)
                return FrameCamera(intrinsics, pinhole_camera(intrinsics, True))
            except IntrinsicsError as bad:
                # a bad calibration: the affine crop, never an assumed camera that could hide the problem
                return FrameCamera(None, PinholeCamera.assumed(image_shape), bad.reason, str(bad))
        if self.use_camera_info:
            fallback, error = MISSING, ("use_camera_info is true but no camera_info has arrived yet: check that "
                                        "the camera driver publishes it on the remapped camera_info topic")
        if hfov > 0:
            height, width = image_shape[:2]
            intrinsics = PinholeIntrinsics.from_horizontal_fov(math.radians(hfov), int(width), int(height))
            return FrameCamera(intrinsics, pinhole_camera(intrinsics, False), fallback, error)
        return FrameCamera(None, PinholeCamera.assumed(image_shape), fallback, error)
