"""The ROS-free StarMap pipeline: (RGB image, detection boxes) -> per-object keypoints and orientations.

One pipeline serves the node, the bag tools and the tests. For a frame it validates the boxes
(``boxes.validate_boxes``), cuts one square crop per kept box, normalises them (``ModelSpec.normalize``), runs
all crops in one batched model call, and decodes each output (``decode.decode``), solves its viewpoint
(``viewpoint.solve_viewpoint``) and names its keypoints (``keypoint_ids.assign_keypoint_ids`` with the model's
own category templates, ``ModelSpec.templates_json``).

Crops: without camera intrinsics, today's affine crop (``crop.crop_transform_for_box`` + ``warp_crop``): the
crop is treated as seen along the camera axis (the paper's weak-perspective approximation), which is wrong by
up to the angle between the optical axis and the object's ray for a box away from the image centre. With
``intrinsics`` (``core.intrinsics.PinholeIntrinsics``), the perspective-correct crop
(``perspective.perspective_crop_for_box``): a virtual camera turned by R_v toward the box centre.

Frames: the network's rotation goes from the object's canonical frame to the crop camera's view frame
(x right, y up, z toward the camera; ``ObjectResult.rotation_view``). ``rotation_optical`` / ``quaternion``
are in the real image's optical frame (x right, y down, z forward): ``geometry.view_to_optical`` of it, and
for a perspective crop then ``R_v^T @`` that (``ObjectResult.virtual_rotation`` holds R_v). Keypoints are
reported in original-image pixels (0-based, x = column), through the crop's inverse map.

``process_outputs`` is split out so that cached network outputs can be decoded again with other settings
(the bag tuning tool) without re-running the model. The result dataclasses live in ``runtime.results`` and
are importable from here as well.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from starmap_ros.core.boxes import Boxes, box_drop_reasons, validate_boxes
from starmap_ros.core.crop import CropMap, crop_transform_for_box
from starmap_ros.core.decode import Keypoints, decode_batch
from starmap_ros.core.depth_refine import DEPTH_WEIGHT, REFINE_MAX_DEG, check_refine_settings
from starmap_ros.core.geometry import quaternion_from_matrix, view_to_optical
from starmap_ros.core.intrinsics import PinholeIntrinsics
from starmap_ros.core.keypoint_ids import Template, assign_keypoint_ids, nearest_template_points, templates_from_json
from starmap_ros.core.perspective import perspective_crop_for_box, real_optical_rotation
from starmap_ros.core.symmetry import NO_SYMMETRY, Symmetry, canonical_representative
from starmap_ros.core.viewpoint import METHODS, ViewpointSolution, solve_viewpoints
from starmap_ros.runtime.model_spec import ModelSpec
from starmap_ros.runtime.results import (
    REJECTED_PREFIX,
    STATUS_DEGENERATE,
    STATUS_OK,
    STATUS_TOO_FEW,
    FrameResult,
    FrameTiming,
    ObjectResult,
    PreparedCrops,
)

__all__ = ["DecodeConfig", "ModelRunner", "StarMapPipeline"]

class ModelRunner(Protocol):
    """What the pipeline needs from a model: its ``ModelSpec`` and a batched ``run`` (``StarMapSession``)."""

    spec: ModelSpec

    def run(self, batch: np.ndarray) -> np.ndarray:  # float32 (N, 3, S, S) -> (N, 5, G, G)
        ...


@dataclass(frozen=True)
class DecodeConfig:
    """Per-frame settings. peak_threshold: starmap value a peak must exceed; crop_scale: crop side / longer
    box side; max_detections: boxes kept per frame (highest scores); min_box_size: longer box side in image
    px below which a box is rejected; min_keypoints: peaks needed for a viewpoint (>= 3); solver: "depth"
    (similarity with the depth channel) or "pnp" (weak-perspective); depth_weight, refine_max_deg: the depth
    solver's refinement (the depth residual's weight relative to u and v, in (0, 1], 1 = the paper's closed-form
    fit; degrees the refined rotation may move, 0 = no refinement; ``core.depth_refine``); keypoint_id_max_distance:
    canonical-unit cut-off for template ids (None = always the nearest); max_peaks: keep the highest peaks (None =
    all).
    """

    peak_threshold: float = 0.05
    crop_scale: float = 1.5
    max_detections: int = 20
    min_box_size: float = 4.0
    min_keypoints: int = 3
    solver: str = "depth"
    depth_weight: float = DEPTH_WEIGHT
    refine_max_deg: float = REFINE_MAX_DEG
    keypoint_id_max_distance: float | None = None
    max_peaks: int | None = None

    def __post_init__(self) -> None:
        checks = [
            (np.isfinite(self.peak_threshold), "peak_threshold must be a finite number (starmap units, 0-1)"),
            (np.isfinite(self.crop_scale) and self.crop_scale > 0,
             "crop_scale must be > 0 (1.5 in the paper)"),
            (int(self.max_detections) >= 1, "max_detections must be >= 1"),
            (np.isfinite(self.min_box_size) and self.min_box_size >= 0, "min_box_size must be >= 0 pixels"),
            (int(self.min_keypoints) >= 3, "min_keypoints must be >= 3 (a rotation needs three points)"),
            (self.solver in METHODS, f"solver must be one of {METHODS}"),
            (self.keypoint_id_max_distance is None or self.keypoint_id_max_distance > 0,
             "keypoint_id_max_distance must be > 0 canonical units or None (no cut-off)"),
            (self.max_peaks is None or int(self.max_peaks) >= 1,
             "max_peaks must be >= 1 or None (all peaks)"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"DecodeConfig: {message}; got {self}")
        try:
            check_refine_settings(self.depth_weight, self.refine_max_deg)
        except ValueError as error:
            raise ValueError(f"DecodeConfig: {error}; got {self}") from None

    def with_changes(self, **changes) -> DecodeConfig:
        """A validated copy with some fields changed (raises ValueError naming the bad one)."""
        return replace(self, **changes)


def _as_boxes(boxes) -> Boxes:
    if isinstance(boxes, Boxes):
        return boxes
    xyxy = np.asarray(boxes, dtype=np.float64)
    if xyxy.size and (xyxy.ndim != 2 or xyxy.shape[1] != 4):
        raise ValueError(f"boxes must be a Boxes or an (N, 4) array of (x_min, y_min, x_max, y_max), "
                         f"got shape {xyxy.shape}")
    n = xyxy.shape[0] if xyxy.size else 0
    return Boxes(xyxy.reshape(n, 4), np.ones(n), ("",) * n)


def _check_image(image) -> np.ndarray:
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3 or min(arr.shape[:2]) < 1:
        raise ValueError(f"image must be an RGB uint8 array (H, W, 3), got shape {arr.shape} dtype "
                         f"{arr.dtype} (convert messages with image_codec.image_to_array)")
    return arr


def _as_intrinsics(intrinsics) -> PinholeIntrinsics | None:
    """None, a PinholeIntrinsics, or a 3 x 3 K (pixels, no distortion) -> PinholeIntrinsics or None."""
    if intrinsics is None or isinstance(intrinsics, PinholeIntrinsics):
        return intrinsics
    return PinholeIntrinsics.from_matrix(intrinsics)


def model_symmetries(spec: ModelSpec) -> dict[str, Symmetry]:
    """Category -> Symmetry from the model's ``starmap.symmetries`` metadata (empty when it has none)."""
    try:
        return {c: Symmetry.from_text(t) for c, t in json.loads(getattr(spec, "symmetries_json", "{}")).items()}
    except (ValueError, TypeError, AttributeError) as error:
        raise ValueError(f"the model's symmetries metadata is malformed: {error}") from error


def symmetric_representative(rotation: np.ndarray, symmetry: Symmetry) -> np.ndarray:
    """The one orientation published for a symmetric category (canonical -> view, (3, 3)): the class's
    ``canonical_representative`` when nothing breaks the symmetry; kept as estimated when a feature may break
    it (``broken_by``: a visible label is what made the estimate unique) or without symmetry."""
    if not symmetry.is_symmetric or symmetry.broken_by:
        return rotation
    return canonical_representative(rotation, symmetry)


def _finite_scores(keypoints: Keypoints) -> Keypoints:
    """Drop keypoints with non-finite scores (a broken model; counted as non_finite_crops)."""
    finite = np.isfinite(keypoints.scores)
    return keypoints if finite.all() else keypoints.subset(finite)


class StarMapPipeline:
    """Crops, one batched model call, decoding. ``runner``: a ``StarMapSession`` or anything with ``spec``
    and ``run``. ``class_names`` maps a detection class id (string) to a template category; ids not in it
    are used as category names themselves, and unknown categories get keypoint ids -1. ``templates``
    replaces the model's own category templates (the evaluation scores ids against its data's templates)."""

    def __init__(self, runner: ModelRunner, config: DecodeConfig | None = None,
                 class_names: dict[str, str] | None = None, templates: dict[str, Template] | None = None):
        self.runner = runner
        self.spec: ModelSpec = runner.spec
        self.config = config or DecodeConfig()
        self.class_names = dict(class_names or {})
        self.templates: dict[str, Template] = dict(templates) if templates is not None else \
            self._model_templates()
        self.symmetries: dict[str, Symmetry] = model_symmetries(self.spec)

    def _model_templates(self) -> dict[str, Template]:
        try:
            return templates_from_json(json.loads(self.spec.templates_json))
        except (ValueError, TypeError) as error:
            raise ValueError(f"the model's templates metadata is malformed: {error}") from error

    def category_of(self, class_id: str) -> str:
        return self.class_names.get(class_id, class_id)

    def prepare_crops(self, image: np.ndarray, boxes=None, config: DecodeConfig | None = None,
                      intrinsics=None) -> PreparedCrops:
        """Validate boxes (None = the whole image is one object) and build the normalised crop batch.

        ``intrinsics``: None for affine crops, or a ``PinholeIntrinsics`` (or a 3 x 3 K) of this image for
        perspective crops; intrinsics that do not fit the image raise an ``intrinsics.IntrinsicsError``.
        """
        cfg = config or self.config
        img = _check_image(image)
        camera = _as_intrinsics(intrinsics)
        if camera is not None:
            camera.check_image_shape(img.shape)
        all_boxes = Boxes.whole_image(img.shape) if boxes is None else _as_boxes(boxes)
        kept, kept_indices, dropped = validate_boxes(all_boxes, img.shape, cfg.min_box_size,
                                                     cfg.max_detections)
        size = int(self.spec.input_size)
        if camera is None:
            transforms = [crop_transform_for_box(box, size, cfg.crop_scale, img.shape) for box in kept.xyxy]
        else:
            transforms = [perspective_crop_for_box(box, size, camera, cfg.crop_scale, img.shape)
                          for box in kept.xyxy]
        crops = np.empty((len(transforms), size, size, 3), dtype=np.uint8)
        for i, transform in enumerate(transforms):
            transform.warp(img, out=crops[i])  # one warp straight into the batch, no copy
        # the per-box reasons come from the same rule validate_boxes applied (boxes.box_drop_reasons)
        rejected = {i: reason for i, reason in enumerate(box_drop_reasons(all_boxes, img.shape, cfg.min_box_size,
                                                                          cfg.max_detections))
                    if reason is not None} if len(kept) < len(all_boxes) else {}
        return PreparedCrops(self.spec.normalize(crops), all_boxes, transforms, kept, kept_indices, rejected,
                             dropped)

    def process(self, image: np.ndarray, boxes=None, config: DecodeConfig | None = None,
                intrinsics=None) -> FrameResult:
        """Run the pipeline on an RGB uint8 (H, W, 3) image and Boxes / (N, 4) boxes (None = whole image).

        ``config`` overrides the pipeline's DecodeConfig for this frame; ``intrinsics`` (a PinholeIntrinsics
        or a 3 x 3 K of this image) switches to perspective-correct crops (see ``prepare_crops``).
        """
        cfg = config or self.config
        start = time.perf_counter()
        prepared = self.prepare_crops(image, boxes, cfg, intrinsics)
        after_crop = time.perf_counter()
        outputs = self.runner.run(prepared.batch) if len(prepared.transforms) else \
            np.zeros((0, 5, self.spec.output_size, self.spec.output_size), np.float32)
        after_model = time.perf_counter()
        decoded = self.process_outputs(outputs, prepared.transforms, prepared.kept, prepared.kept_indices,
                                       cfg)
        objects = self._merge(decoded, prepared.rejected, prepared.boxes)
        non_finite = int(np.count_nonzero(~np.isfinite(outputs).reshape(len(outputs), -1).all(axis=1))) \
            if len(outputs) else 0
        timing = FrameTiming((after_crop - start) * 1e3, (after_model - after_crop) * 1e3,
                             (time.perf_counter() - after_model) * 1e3)
        return FrameResult(objects, dict(prepared.dropped), timing, tuple(np.shape(image)[:2]), boxes is None,
                           non_finite)

    def _merge(self, decoded: list[ObjectResult], rejected: dict[int, str], boxes: Boxes
               ) -> list[ObjectResult]:
        objects = {o.detection_index: o for o in decoded}
        for index, reason in rejected.items():
            objects[index] = self._rejected_object(index, boxes, reason)
        return [objects[i] for i in sorted(objects)]

    def _rejected_object(self, index: int, boxes: Boxes, reason: str) -> ObjectResult:
        class_id = boxes.class_ids[index]
        return ObjectResult(index, np.array(boxes.xyxy[index]), class_id, self.category_of(class_id),
                            float(boxes.scores[index]), REJECTED_PREFIX + reason, np.zeros((0, 2)),
                            np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0))

    def process_outputs(self, outputs: np.ndarray, transforms: list[CropMap], boxes: Boxes,
                        detection_indices=None, config: DecodeConfig | None = None) -> list[ObjectResult]:
        """Decode network outputs (N, 5, G, G) of the crops ``transforms`` of the kept ``boxes`` (N of each).

        detection_indices: (N,) index of each box in the frame's input (default 0..N-1).
        """
        cfg = config or self.config
        out = np.asarray(outputs)
        n = len(transforms)
        if out.ndim != 4 or out.shape[0] != n or len(boxes) != n:
            raise ValueError(f"process_outputs: need outputs (N, 5, G, G), N transforms and N boxes; got "
                             f"outputs {out.shape}, {n} transforms, {len(boxes)} boxes")
        indices = np.arange(n) if detection_indices is None else np.asarray(detection_indices).reshape(-1)
        # peaks of all crops and the depth solve in vectorised passes; ids and messages stay per object
        keypoints = [_finite_scores(k) for k in decode_batch(out, cfg.peak_threshold, cfg.max_peaks)] if n else []
        solutions = solve_viewpoints(keypoints, cfg.solver, cfg.min_keypoints, cfg.depth_weight,
                                     cfg.refine_max_deg) if n else []
        return [self._decode_object(keypoints[i], solutions[i], transforms[i], boxes, i, int(indices[i]), cfg)
                for i in range(n)]

    def _decode_object(self, keypoints: Keypoints, solution: ViewpointSolution | None, transform: CropMap,
                       boxes: Boxes, i: int, detection_index: int, cfg: DecodeConfig) -> ObjectResult:
        grid = int(keypoints.grid_shape[1])
        xy = transform.grid_to_image(keypoints.grid_xy, grid) if len(keypoints) else np.zeros((0, 2))
        class_id = boxes.class_ids[i]
        category = self.category_of(class_id)
        template = self.templates.get(category)
        if template is None:
            ids, nearest = np.full(len(keypoints), -1, dtype=np.int64), None
        else:
            ids, _ = assign_keypoint_ids(keypoints.canview, template, cfg.keypoint_id_max_distance)
            nearest = nearest_template_points(keypoints.canview, template)
        common = dict(detection_index=detection_index, box=np.array(boxes.xyxy[i]), class_id=class_id,
                      category=category, detection_score=float(boxes.scores[i]), keypoints_xy=xy,
                      keypoint_scores=keypoints.scores, keypoint_ids=ids, canview=keypoints.canview,
                      depth=keypoints.depth, transform=transform, template_points=nearest)
        if len(keypoints) < cfg.min_keypoints:
            return ObjectResult(status=STATUS_TOO_FEW, **common)
        if solution is None:
            return ObjectResult(status=STATUS_DEGENERATE, **common)
        symmetry = self.symmetries.get(category, NO_SYMMETRY)
        rotation = symmetric_representative(solution.rotation, symmetry)
        optical = view_to_optical(rotation)
        virtual = transform.virtual_rotation
        if virtual is not None:  # the answer is in the virtual camera: back to the real one
            optical = real_optical_rotation(optical, virtual)
        return ObjectResult(status=STATUS_OK, rotation_view=rotation, rotation_optical=optical,
                            quaternion=quaternion_from_matrix(optical), scale=float(solution.scale),
                            residual=float(solution.residual), virtual_rotation=virtual,
                            symmetry=symmetry.to_text(), **common)
