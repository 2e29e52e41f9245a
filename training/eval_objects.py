"""The evaluation's per-object loop, through the node's pipeline (``starmap_ros.runtime.pipeline``).

Each record (one object: image, box, ground truth) is cropped by ``StarMapPipeline.prepare_crops`` (the node's
box rules, crop and normalisation), ``config.batch_size`` crops go through one model call, and the outputs are
decoded, solved and given keypoint ids by ``StarMapPipeline.process_outputs``, so the evaluation and the node
decode identically. The ground-truth ablation (paper Table 4) writes target channels into the output batch and
decodes it again with ``process_outputs``. A box the pipeline rejects (too small, outside the image) gets no
crop: the object counts as a failure (no estimate, no keypoints), as it would on the robot.

Crops (``EvalConfig.crop``): "record" (default) cuts each record's own crop, as the node does with the same
camera: the perspective crop (``core.perspective``, the record's ``camera_intrinsics()``) for a perspective
record (``SampleRecord.perspective_crop``: the synthetic wide-camera option), the affine crop for every other
one (the default synthetic scenes, Pascal3D+ / ObjectNet3D, whose convention already looks along the object's
ray). "affine" cuts the affine crop for every record, the node without CameraInfo: on perspective records it
shows the error the perspective crop removes.

Frames: the rotation error compares the pipeline's ``rotation_optical`` (always the real camera's optical
frame, R_v^T applied for a perspective crop) with the ground truth in the real camera's optical frame
(``D @ SampleRecord.camera_rotation()``, D = diag(1, -1, -1)): like with like for both crops. For a record
that is not a perspective one this is the same angle as view frame against ``rotation()``.

Per object: rotation errors (radians, geodesic; None = no estimate) per ablation variant and solver, PCK
counts with learned and oracle ids, the channel samples of ``training.channel_errors``, the crop cut and the
off-axis angle (degrees between the real optical axis and the box-centre ray; None without a calibrated
camera).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.depth_refine import DEPTH_WEIGHT, REFINE_MAX_DEG, check_refine_settings
from starmap_ros.core.geometry import rotation_error, view_to_optical
from starmap_ros.core.intrinsics import PinholeIntrinsics
from starmap_ros.core.keypoint_ids import Template
from starmap_ros.core.metrics import pck_learned, pck_oracle
from starmap_ros.core.perspective import virtual_camera_rotation
from starmap_ros.core.symmetry import Symmetry, symmetry_aware_error
from starmap_ros.core.viewpoint import METHODS
from starmap_ros.runtime.flip_test import with_flip_test
from starmap_ros.runtime.pipeline import DecodeConfig, ModelRunner, StarMapPipeline
from starmap_ros.runtime.results import REJECTED_PREFIX, ObjectResult, PreparedCrops
from starmap_ros.starmap import StarMap
from training.channel_errors import channel_samples
from training.dataset import crop_labels, load_rgb
from training.records import SampleRecord
from training.targets import TargetConfig, make_targets

# Ablation variants: which output channels are replaced by the ground-truth target (paper Table 4).
VARIANT_CHANNELS: dict[str, tuple[int, ...]] = {
    "predicted": (),
    "gt_starmap": (0,),
    "gt_starmap_canview": (0, 1, 2, 3),
    "gt_starmap_depth": (0, 4),
    "gt_all": (0, 1, 2, 3, 4),
}
CROP_MODES = ("record", "affine")  # EvalConfig.crop (module docstring)


@dataclass(frozen=True)
class EvalConfig:
    """threshold: starmap peak threshold; alpha: PCK fraction of the box size; batch_size: crops per call;
    flip_test: average with the mirrored crop; min_keypoints: peaks a viewpoint needs; crop_scale: crop side /
    longer box side; sigma: ground-truth starmap Gaussian (output-grid px) of the ablation (use the training one);
    crop: "record" (each record's own crop: perspective for perspective records) or "affine" (module docstring);
    depth_weight, refine_max_deg: the depth solver's refinement (``core.depth_refine``; 1 / 0: the paper's
    closed-form fit).
    """

    threshold: float = 0.05
    alpha: float = 0.1
    batch_size: int = 32
    flip_test: bool = False
    min_keypoints: int = 3
    crop_scale: float = 1.5
    sigma: float = 1.75
    crop: str = "record"
    depth_weight: float = DEPTH_WEIGHT
    refine_max_deg: float = REFINE_MAX_DEG

    def __post_init__(self) -> None:
        if not (0.0 <= self.threshold < 1.0 and 0.0 < self.alpha <= 1.0 and self.batch_size >= 1):
            raise ValueError(f"EvalConfig: need 0 <= threshold < 1, 0 < alpha <= 1, batch_size >= 1: {self}")
        if self.crop not in CROP_MODES:
            raise ValueError(f"EvalConfig: crop must be one of {CROP_MODES}, got {self.crop!r}")
        check_refine_settings(self.depth_weight, self.refine_max_deg)

    def decode_config(self, solver: str = "depth") -> DecodeConfig:
        """The node's DecodeConfig with this evaluation's threshold, crop scale and minimum keypoints."""
        return DecodeConfig(peak_threshold=self.threshold, crop_scale=self.crop_scale,
                            min_keypoints=self.min_keypoints, solver=solver, depth_weight=self.depth_weight,
                            refine_max_deg=self.refine_max_deg)


def evaluation_pipeline(runner: ModelRunner, templates: dict[str, Template], config: EvalConfig
                        ) -> StarMapPipeline:
    """The node's pipeline over ``runner`` (flip-tested when asked) with the data's templates for the ids."""
    model = with_flip_test(runner, config.flip_test)
    return StarMap.from_runner(model, config.decode_config(), templates=templates).pipeline


@dataclass(frozen=True)
class PreparedRecord:
    """One record's crop as the pipeline made it; target and mask (5, G, G) are None for a rejected box."""

    record: SampleRecord
    crops: PreparedCrops
    target: np.ndarray | None
    mask: np.ndarray | None

    @property
    def has_crop(self) -> bool:
        return len(self.crops.transforms) == 1


def record_intrinsics(record: SampleRecord, config: EvalConfig) -> PinholeIntrinsics | None:
    """The camera to cut ``record``'s crop with: its intrinsics for a perspective record in "record" mode
    (the node with that camera's CameraInfo), else None (the affine crop)."""
    return record.camera_intrinsics() if config.crop == "record" and record.perspective_crop else None


def crop_ground_truth(record: SampleRecord, transform) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3, canonical -> view frame of the crop's camera) and keypoint depths (K,, image px) that
    ``transform`` shows, for the ablation's targets. A perspective record under an affine crop is seen by the
    real camera: ``camera_rotation()``, depths at the centre's real optical z (the virtual distance times the
    cosine of the off-axis angle, R_v[2, 2]); otherwise ``dataset.crop_labels``."""
    virtual = record.virtual_rotation()
    if virtual is None or transform.virtual_rotation is not None:
        return crop_labels(record, transform)
    rotation = record.camera_rotation()
    distance = record.viewpoint.distance * float(virtual[2, 2])
    return rotation, (record.arrays()["canonical"] @ rotation.T)[:, 2] * record.viewpoint.focal / distance


def off_axis_deg(record: SampleRecord) -> float | None:
    """Degrees between the real optical axis and the ray through the box centre, for a record with a calibrated
    camera (perspective records); None otherwise."""
    if not record.perspective_crop:
        return None
    camera = record.camera_intrinsics()
    x0, y0, x1, y1 = record.box
    centre = camera.undistort_pixels([((x0 + x1) / 2.0, (y0 + y1) / 2.0)])[0]
    return float(np.rad2deg(np.arccos(np.clip(virtual_camera_rotation(camera, centre)[2, 2], -1.0, 1.0))))


def prepare_record(pipeline: StarMapPipeline, record: SampleRecord, root: str, config: EvalConfig
                   ) -> PreparedRecord:
    """Crop the record's box as the node does (class id = the record's category; the record's camera for a
    perspective crop, ``record_intrinsics``) and build its targets."""
    path = record.image_path if os.path.isabs(record.image_path) else os.path.join(root, record.image_path)
    boxes = Boxes(np.asarray(record.box, dtype=np.float64)[None], np.ones(1), (record.category,))
    crops = pipeline.prepare_crops(load_rgb(path), boxes, intrinsics=record_intrinsics(record, config))
    if not crops.transforms:
        return PreparedRecord(record, crops, None, None)
    arrays = record.arrays()
    spec = pipeline.spec
    target_config = TargetConfig(spec.input_size, spec.output_size, config.sigma, config.crop_scale)
    _, depth_px = crop_ground_truth(record, crops.transforms[0])
    target, mask = make_targets(
        arrays["xy"], arrays["visible"], arrays["canonical"], depth_px, crops.transforms[0], target_config,
        depth_valid=bool(record.extra.get("viewpoint_annotated", True)),
    )
    return PreparedRecord(record, crops, target, mask)


def decode_variants(pipeline: StarMapPipeline, outputs: np.ndarray, prepared: list[PreparedRecord],
                    config: EvalConfig) -> dict[str, list[ObjectResult]]:
    """``process_outputs`` of the outputs (N, 5, G, G) of the records with a crop, once per "variant/solver"
    key, with that variant's channels taken from the targets."""
    transforms = [p.crops.transforms[0] for p in prepared]
    boxes = Boxes(np.concatenate([p.crops.kept.xyxy for p in prepared]) if prepared else np.zeros((0, 4)),
                  np.ones(len(prepared)), tuple(p.record.category for p in prepared))
    targets = np.stack([p.target for p in prepared]) if prepared else None
    decoded = {}
    for variant, channels in VARIANT_CHANNELS.items():
        mixed = outputs.copy()
        if channels and prepared:
            mixed[:, list(channels)] = targets[:, list(channels)]
        for method in METHODS:
            decoded[f"{variant}/{method}"] = pipeline.process_outputs(mixed, transforms, boxes,
                                                                      config=config.decode_config(method))
    return decoded


def template_order(record: SampleRecord, template: Template) -> tuple[np.ndarray, np.ndarray]:
    """The record's keypoints (image px, visibility) in the template's order; names it lacks are invisible."""
    arrays = record.arrays()
    index = {name: i for i, name in enumerate(record.keypoint_names)}
    xy = np.zeros((len(template.names), 2))
    visible = np.zeros(len(template.names), dtype=bool)
    for k, name in enumerate(template.names):
        if name in index:
            xy[k] = arrays["xy"][index[name]]
            visible[k] = arrays["visible"][index[name]]
    return xy, visible


def keypoint_counts(found: ObjectResult | None, record: SampleRecord, template: Template | None, alpha: float
                    ) -> dict[str, list[int] | None]:
    """PCK (correct, total) with learned ids (None without a template) and oracle ids for one object; ``found``
    None (a rejected box) means no predicted keypoints. Distances in image pixels."""
    pred_xy = np.zeros((0, 2)) if found is None else found.keypoints_xy
    arrays = record.arrays()
    box = (record.box[3] - record.box[1], record.box[2] - record.box[0])
    oracle = pck_oracle(pred_xy, arrays["xy"], arrays["visible"], box, alpha)
    learned = None
    if template is not None:
        ids = np.zeros(0, np.int64) if found is None else found.keypoint_ids
        scores = np.zeros(0) if found is None else found.keypoint_scores
        gt_xy, gt_visible = template_order(record, template)
        learned = pck_learned(pred_xy, ids, scores, gt_xy, gt_visible, box, alpha)
    return {"learned": None if learned is None else list(learned), "oracle": list(oracle)}


def crop_kind(prepared: PreparedRecord) -> str | None:
    """"perspective" or "affine": the crop the pipeline cut for the record; None for a rejected box."""
    if not prepared.has_crop:
        return None
    return "affine" if prepared.crops.transforms[0].virtual_rotation is None else "perspective"


def object_figures(prepared: PreparedRecord, output: np.ndarray | None, decoded: dict[str, ObjectResult] | None,
                   template: Template | None, alpha: float) -> dict[str, Any]:
    """All figures of one object: errors per "variant/solver" key, PCK counts, channel samples, status.

    output (5, G, G) and decoded (key -> the object's result) are None for a rejected box."""
    record = prepared.record
    keys = [f"{variant}/{method}" for variant in VARIANT_CHANNELS for method in METHODS]
    gt_optical = view_to_optical(record.camera_rotation())  # the real camera, as rotation_optical (module doc)
    symmetry = Symmetry.from_text(record.extra.get("view_symmetry", "none"))  # this view's effective symmetry
    errors, sym_errors = {}, {}
    for key in keys:
        result = None if decoded is None else decoded[key]
        has = result is not None and result.rotation_optical is not None
        errors[key] = float(rotation_error(result.rotation_optical, gt_optical)) if has else None
        sym_errors[key] = float(symmetry_aware_error(result.rotation_optical, gt_optical, symmetry)) if has else None
    found = None if decoded is None else decoded["predicted/depth"]
    channels = {"gt": [], "pred": []} if output is None else channel_samples(output, prepared.target, prepared.mask)
    status = found.status if found is not None else REJECTED_PREFIX + ", ".join(prepared.crops.rejected.values())
    return {
        "category": record.category,
        "image": record.image_path,
        "status": status,
        "errors": errors,
        "sym_errors": sym_errors,
        "symmetry": symmetry.to_text(),
        "pck": keypoint_counts(found, record, template, alpha),
        "channels": channels,
        "viewpoint_valid": bool(record.extra.get("viewpoint_annotated", True)),
        "crop": crop_kind(prepared),
        "off_axis_deg": off_axis_deg(record),
    }


def evaluate_chunk(pipeline: StarMapPipeline, prepared: list[PreparedRecord], templates: dict[str, Template],
                   config: EvalConfig) -> list[dict[str, Any]]:
    """Figures of the records of one model call, in order (the crops of the kept boxes in one batch)."""
    cropped = [p for p in prepared if p.has_crop]
    spec = pipeline.spec
    if cropped:
        outputs = np.asarray(pipeline.runner.run(np.concatenate([p.crops.batch for p in cropped])))
    else:
        outputs = np.zeros((0, 5, spec.output_size, spec.output_size), np.float32)
    decoded = decode_variants(pipeline, outputs, cropped, config)
    position = {id(p): i for i, p in enumerate(cropped)}
    results = []
    for p in prepared:
        template = templates.get(p.record.category)
        i = position.get(id(p))
        if i is None:
            results.append(object_figures(p, None, None, template, config.alpha))
        else:
            results.append(object_figures(p, outputs[i], {k: v[i] for k, v in decoded.items()}, template,
                                          config.alpha))
    return results


def evaluate_records(runner: ModelRunner, records: list[SampleRecord], root: str, templates: dict[str, Template],
                     config: EvalConfig, progress: bool = True) -> list[dict[str, Any]]:
    """Per-object figures of ``records`` (images under ``root``), ``config.batch_size`` crops per model call."""
    from tqdm import tqdm

    pipeline = evaluation_pipeline(runner, templates, config)
    results = []
    for begin in tqdm(range(0, len(records), config.batch_size), disable=not progress, desc="evaluate"):
        chunk = records[begin : begin + config.batch_size]
        results += evaluate_chunk(pipeline, [prepare_record(pipeline, r, root, config) for r in chunk], templates,
                                  config)
    return results
