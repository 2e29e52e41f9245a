"""The pipeline's result dataclasses: one ObjectResult per detection, the FrameResult of a frame, the
PreparedCrops (model input) of a frame, and the timing.

Frames: ``rotation_view`` is the network's answer in the view frame of the camera the crop was cut in (x right,
y up, z toward the camera): the real camera for an affine crop, the virtual camera (R_v) for a perspective
crop. ``rotation_optical`` and ``quaternion`` are always in the real camera's optical frame (x right, y down,
z forward): ``diag(1, -1, -1) @ rotation_view``, then ``R_v^T @`` that for a perspective crop
(``core.perspective``). Pixels are original-image pixels (0-based, x = column).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.crop import CropMap

STATUS_OK = "ok"
STATUS_TOO_FEW = "too_few_keypoints"
STATUS_DEGENERATE = "degenerate"
STATUS_LOW_CONFIDENCE = "low_confidence"
REJECTED_PREFIX = "rejected_box:"


@dataclass(frozen=True)
class ObjectResult:
    """One input detection. Arrays: keypoints_xy (K, 2) image px; keypoint_scores, keypoint_ids (-1 = no
    template point), depth (K,) crop-side units toward the camera; canview (K, 3) canonical units.
    rotation_view (3, 3) canonical -> view frame of the crop's camera (the virtual camera for a perspective
    crop), rotation_optical (3, 3) canonical -> the real camera's optical frame, quaternion (x, y, z, w) of
    rotation_optical, scale (canonical -> crop-side units), all None without an estimate (module docstring).
    transform: the crop (None for a rejected box); virtual_rotation: the R_v (3, 3, real -> virtual optical
    frame) applied to the orientation, None for an affine crop or without an estimate; template_points (K, 3)
    canonical units, each keypoint's nearest point of its category's template (the one its id names, no cut-off;
    None when the category has no template), for the confidence's template features.

    Set by ``runtime.refine.FrameRefiner`` (None before it, or without a confidence model / tracker):
    confidence, the calibrated P(rotation error < 30 deg) of the raw estimate; rotation_covariance (3, 3) rad^2,
    about the optical x, y, z axes; track_id across frames; raw_rotation_optical, the pipeline's own
    rotation_optical when the temporal filter replaced rotation_optical / quaternion / rotation_view (or when
    min_confidence hid the estimate: the object then has no estimate, status STATUS_LOW_CONFIDENCE)."""

    detection_index: int
    box: np.ndarray
    class_id: str
    category: str
    detection_score: float
    status: str
    keypoints_xy: np.ndarray
    keypoint_scores: np.ndarray
    keypoint_ids: np.ndarray
    canview: np.ndarray
    depth: np.ndarray
    rotation_view: np.ndarray | None = None
    rotation_optical: np.ndarray | None = None
    quaternion: np.ndarray | None = None
    scale: float | None = None
    residual: float | None = None
    transform: CropMap | None = None
    template_points: np.ndarray | None = None
    virtual_rotation: np.ndarray | None = None
    confidence: float | None = None
    rotation_covariance: np.ndarray | None = None
    track_id: int | None = None
    raw_rotation_optical: np.ndarray | None = None
    symmetry: str = "none"  # the category's symmetry (core.symmetry text); the rotation is its representative

    @property
    def has_estimate(self) -> bool:
        return self.rotation_optical is not None

    @property
    def num_keypoints(self) -> int:
        return int(self.keypoints_xy.shape[0])


@dataclass(frozen=True)
class FrameTiming:
    """Milliseconds spent cropping + normalising, in the model call, and decoding + solving."""

    crop_ms: float = 0.0
    model_ms: float = 0.0
    decode_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.crop_ms + self.model_ms + self.decode_ms


@dataclass(frozen=True)
class FrameResult:
    """All detections of one frame in input order, the rejected-box counts by reason, and the timing.
    non_finite_crops: crops whose model output held NaN or inf (a broken model; such values never become
    keypoints, so those objects usually end without an estimate). low_confidence: estimates that
    ``runtime.refine.FrameRefiner`` hid for a confidence below its ``min_confidence``."""

    objects: list[ObjectResult]
    dropped: dict[str, int]
    timing: FrameTiming
    image_shape: tuple[int, int]
    whole_image: bool = False
    non_finite_crops: int = 0
    low_confidence: int = 0

    @property
    def num_estimates(self) -> int:
        return sum(1 for o in self.objects if o.has_estimate)


@dataclass(frozen=True)
class PreparedCrops:
    """The model input of a frame: batch float32 (N, 3, S, S), one transform per kept box (CropTransform, or
    PerspectiveCropTransform with intrinsics), all input boxes, the kept boxes and their indices into the
    input, each rejected input index's reason, counts by reason."""

    batch: np.ndarray
    boxes: Boxes
    transforms: list[CropMap]
    kept: Boxes
    kept_indices: np.ndarray
    rejected: dict[int, str] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
