"""Per-frame refinement after ``StarMapPipeline.process``: orientation confidence, rotation covariance, tracks and
the optional SO(3) temporal filter. The node and ``starmap-bag run`` call the same ``FrameRefiner``.

Per object with an estimate (``ObjectResult``, returned changed with ``dataclasses.replace``):
- ``confidence``: the calibrated probability that the rotation error is below 30 degrees
  (``core.confidence.ConfidenceModel`` over ``object_confidence_features``); None without a confidence model
  or when the features cannot be computed (degenerate points);
- ``rotation_covariance`` (3, 3) rad^2 about the optical x, y, z axes, the model's table at that confidence
  (the raw measurement's: the filter does not shrink it, so it stays on the conservative side);
- ``track_id``: the ``core.tracking.ObjectTracker`` track (detection id when the detector gives one, else box
  overlap), for every object whose box was not rejected;
- with ``temporal_filter: so3``: ``rotation_optical``, ``quaternion`` and ``rotation_view`` hold the track's
  filtered orientation (``core.so3_filter``), ``raw_rotation_optical`` the pipeline's own;
- ``min_confidence`` > 0: an estimate below it (or without a computable confidence while a model is loaded)
  becomes "no estimate" (status ``low_confidence``; rotations None, the raw one kept in
  ``raw_rotation_optical``), counted in ``FrameResult.low_confidence``; it does not update its track's filter.

The confidence model is a JSON file beside the ONNX model, ``<model stem>.confidence.json``
(``confidence_model_path``); ``FrameRefiner.for_model`` loads it, and ``note`` says once which file it uses or
that there is none (confidence None). A file that exists but does not parse raises ValueError naming it.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.confidence import ConfidenceModel, object_confidence_features
from starmap_ros.core.geometry import optical_to_view, quaternion_from_matrix
from starmap_ros.core.so3_filter import FilterConfig
from starmap_ros.core.tracking import ObjectTracker
from starmap_ros.runtime.results import REJECTED_PREFIX, STATUS_LOW_CONFIDENCE, FrameResult, ObjectResult

TEMPORAL_FILTERS = ("none", "so3")
CONFIDENCE_SUFFIX = ".confidence.json"
_LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class RefineConfig:
    """temporal_filter: "none" (raw orientations; tracks still get ids) or "so3" (filtered orientations in every
    output); min_confidence in [0, 1]: estimates below it become "no estimate" (0 = nothing hidden);
    filter: the SO(3) filter and tracker settings (gain, gate, jump frames, track_timeout seconds, min IoU)."""

    temporal_filter: str = "none"
    min_confidence: float = 0.0
    filter: FilterConfig = field(default_factory=FilterConfig)

    def __post_init__(self) -> None:
        if self.temporal_filter not in TEMPORAL_FILTERS:
            raise ValueError(f"RefineConfig: temporal_filter must be one of {TEMPORAL_FILTERS}, "
                             f"got {self.temporal_filter!r}")
        if not (math.isfinite(self.min_confidence) and 0.0 <= self.min_confidence <= 1.0):
            raise ValueError(f"RefineConfig: min_confidence must be in [0, 1] (0 = nothing hidden), "
                             f"got {self.min_confidence}")
        if not isinstance(self.filter, FilterConfig):
            raise ValueError("RefineConfig: filter must be a core.so3_filter.FilterConfig")


def confidence_model_path(model_path) -> Path:
    """The confidence JSON that belongs to an ONNX model: ``<dir>/<stem>.confidence.json``."""
    path = Path(model_path)
    return path.with_name(path.stem + CONFIDENCE_SUFFIX)


def load_confidence_model(model_path=None, confidence_path=None) -> tuple[ConfidenceModel | None, str]:
    """(model or None, a one-line note). ``confidence_path`` names the JSON explicitly (it must exist);
    otherwise the file beside ``model_path`` is used when present. Raises ValueError for a file that exists
    but is not a confidence model of this code's features."""
    if confidence_path:
        path = Path(confidence_path)
        if not path.is_file():
            raise ValueError(f"confidence model {path} does not exist (fit one with python -m training.calibrate)")
    elif model_path:
        path = confidence_model_path(model_path)
        if not path.is_file():
            return None, (f"no confidence model at {path}: orientation confidence and rotation covariance are "
                          f"not available (fit one with make confidence)")
    else:
        return None, "no model path given: orientation confidence and rotation covariance are not available"
    return ConfidenceModel.load(path), f"orientation confidence from {path}"


def _usable_box(obj: ObjectResult) -> bool:
    return not obj.status.startswith(REJECTED_PREFIX) and bool(np.all(np.isfinite(obj.box)))


class FrameRefiner:
    """Adds confidence, covariance and track ids to a ``FrameResult`` and applies the temporal filter and
    ``min_confidence`` (module doc). Keeps the tracks between calls: one refiner per camera stream."""

    def __init__(self, confidence_model: ConfidenceModel | None = None, config: RefineConfig | None = None,
                 note: str = ""):
        self.model = confidence_model
        self.source: Path | None = None  # the confidence JSON that ``for_model`` loaded (None: none, or given)
        self.config = config or RefineConfig()
        self.tracker = ObjectTracker(self.config.filter)
        self.note = note or ("orientation confidence from the given model" if confidence_model is not None
                             else "no confidence model: orientation confidence is not available")
        if confidence_model is None and self.config.min_confidence > 0:
            self.note += "; min_confidence cannot apply without a confidence model (nothing is hidden)"
        _LOG.info("FrameRefiner: %s", self.note)

    @classmethod
    def for_model(cls, model_path=None, config: RefineConfig | None = None, confidence_path=None) -> FrameRefiner:
        """A refiner with the confidence model beside ``model_path`` (or ``confidence_path``), if any."""
        model, note = load_confidence_model(model_path, confidence_path)
        refiner = cls(model, config, note)
        if model is not None:
            refiner.source = Path(confidence_path) if confidence_path else confidence_model_path(model_path)
        return refiner

    def reset(self) -> None:
        """Forget every track (a new stream, a bag played again)."""
        self.tracker.reset()

    def set_config(self, config: RefineConfig) -> None:
        """Apply new settings from the next frame on (run-time parameters): the tracks are kept when the filter
        settings are unchanged, else they start again with the new ones (new track ids, none reused)."""
        if config.filter != self.config.filter:
            self.tracker = ObjectTracker(config.filter, first_track_id=self.tracker.next_track_id)
        self.config = config

    def assess(self, obj: ObjectResult) -> tuple[float | None, np.ndarray | None]:
        """(confidence, rotation covariance (3, 3) rad^2) of one object; (None, None) without a model or estimate."""
        if self.model is None or not obj.has_estimate:
            return None, None
        features = object_confidence_features(obj)
        if features is None:
            return None, None
        probability, covariance = self.model.assess(features, obj.category)
        return (probability, covariance) if math.isfinite(probability) else (None, None)

    def _hidden(self, confidence: float | None) -> bool:
        threshold = self.config.min_confidence
        if self.model is None or threshold <= 0:
            return False
        return confidence is None or confidence < threshold

    def refine(self, frame: FrameResult, boxes: Boxes | None = None, stamp_ns: int | None = None) -> FrameResult:
        """The refined copy of one frame. boxes: the frame's input ``Boxes`` (their ``ids`` are the detection
        ids for tracking; None or an array: match by overlap); stamp_ns: the image stamp in nanoseconds (None:
        the monotonic clock, for callers without stamps)."""
        stamp = time.monotonic_ns() if stamp_ns is None else int(stamp_ns)
        ids = boxes.ids if isinstance(boxes, Boxes) and len(boxes) == len(frame.objects) else None
        objects, hidden = [], 0
        for obj in frame.objects:
            confidence, covariance = self.assess(obj)
            obj = replace(obj, confidence=confidence, rotation_covariance=covariance)
            if obj.has_estimate and self._hidden(confidence):
                obj = replace(obj, status=STATUS_LOW_CONFIDENCE, raw_rotation_optical=obj.rotation_optical,
                              rotation_view=None, rotation_optical=None, quaternion=None)
                hidden += 1
            objects.append(obj)
        objects = self._track(objects, ids, stamp)
        return replace(frame, objects=objects, low_confidence=frame.low_confidence + hidden)

    def _track(self, objects: list[ObjectResult], ids, stamp: int) -> list[ObjectResult]:
        """Track ids (and with so3 the filtered orientation) for the objects whose boxes were kept."""
        tracked = [i for i, o in enumerate(objects) if _usable_box(o)]
        results = self.tracker.update(
            stamp, np.array([objects[i].box for i in tracked]).reshape(-1, 4),
            [objects[i].rotation_optical for i in tracked], [objects[i].confidence for i in tracked],
            None if ids is None else [ids[objects[i].detection_index] for i in tracked],
            [objects[i].class_id for i in tracked])
        out = list(objects)
        for i, result in zip(tracked, results):
            obj = replace(objects[i], track_id=result.track_id)
            if self.config.temporal_filter == "so3" and result.rotation is not None:
                obj = _with_orientation(obj, result.rotation)
            out[i] = obj
        return out


def _with_orientation(obj: ObjectResult, rotation_optical: np.ndarray) -> ObjectResult:
    """``obj`` with its orientation replaced (optical frame), the raw one kept; rotation_view follows
    (through R_v for a perspective crop: view = diag(1, -1, -1) @ R_v @ optical)."""
    virtual = obj.virtual_rotation
    in_crop_camera = rotation_optical if virtual is None else np.asarray(virtual) @ rotation_optical
    return replace(obj, raw_rotation_optical=obj.rotation_optical, rotation_optical=rotation_optical,
                   quaternion=quaternion_from_matrix(rotation_optical), rotation_view=optical_to_view(in_crop_camera))
