"""``StarMap``: ROS-free inference in one call, the package's public facade.

    from starmap_ros import StarMap
    results = StarMap()(image_rgb, boxes)     # the shipped model; boxes (N, 4) x_min, y_min, x_max, y_max px

``image_rgb`` is an RGB uint8 (H, W, 3) array; ``boxes`` a ``core.boxes.Boxes``, an (N, 4) array of corners in
image pixels (0-based, x = column), or None (the whole image is one object). The result is a
``runtime.pipeline.FrameResult``: one ``ObjectResult`` per box, in input order, with keypoints in image pixels
and the rotation from the object's canonical frame to the crop's view frame (``rotation_view``) and to the
image's optical frame (``rotation_optical``; ``quaternion`` in geometry_msgs order x, y, z, w). The node, the
bag tools and the evaluation run this same pipeline object.

After the pipeline, ``runtime.refine.FrameRefiner`` adds each object's calibrated orientation confidence and
rotation covariance (when the model has a ``<model stem>.confidence.json`` beside it; else None) and a track id
across calls; ``refine=RefineConfig(temporal_filter="so3")`` also filters orientations over successive calls
(pass ``stamp_ns``, the image time, for the track timeout) and ``min_confidence`` hides unreliable estimates.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from starmap_ros.core.confidence import ConfidenceModel
from starmap_ros.runtime.package_files import resolve_model_path
from starmap_ros.runtime.pipeline import DecodeConfig, ModelRunner, StarMapPipeline
from starmap_ros.runtime.refine import FrameRefiner, RefineConfig
from starmap_ros.runtime.results import FrameResult


class StarMap:
    """A loaded model and its decode settings. ``model``: an exported StarMap .onnx path (None or "" = the
    shipped ``models/starmap_default.onnx``); ``threads``: ONNX Runtime intra-op threads; ``config``: the
    DecodeConfig (peak threshold, solver, ...); ``class_names``: detection class id -> template category;
    ``refine``: the RefineConfig (temporal filter, min_confidence; default: no filter, nothing hidden);
    ``confidence``: a confidence-model JSON path (None = ``<model stem>.confidence.json`` when it exists)."""

    def __init__(self, model: str | Path | None = None, threads: int = 2, config: DecodeConfig | None = None,
                 class_names: dict[str, str] | None = None, refine: RefineConfig | None = None,
                 confidence: str | Path | None = None):
        from starmap_ros.runtime.session import StarMapSession  # onnxruntime only when a model is opened

        self.model_path = resolve_model_path(str(model or ""))
        self.session = StarMapSession(self.model_path, threads=threads)
        self.pipeline = StarMapPipeline(self.session, config, class_names)
        self.refiner = FrameRefiner.for_model(self.model_path, refine, confidence)

    @classmethod
    def from_runner(cls, runner: ModelRunner, config: DecodeConfig | None = None,
                    class_names: dict[str, str] | None = None, refine: RefineConfig | None = None,
                    confidence_model: ConfidenceModel | None = None, templates=None,
                    refiner: FrameRefiner | None = None) -> StarMap:
        """A facade over any runner with ``spec`` and ``run`` (an ONNX session the bag tools opened with the node's
        settings, a PyTorch model in evaluation, a test double). ``templates``: keypoint templates other than the
        model's (the evaluation's data); ``refiner``: a ready FrameRefiner (the node's, from its parameters)
        instead of one built from ``refine`` and ``confidence_model``."""
        self = cls.__new__(cls)
        self.model_path = getattr(runner, "path", None)
        self.session = runner
        self.pipeline = StarMapPipeline(runner, config, class_names, templates=templates)
        self.refiner = refiner if refiner is not None else FrameRefiner(confidence_model, refine)
        return self

    @property
    def spec(self):
        """The model's ``ModelSpec`` (input size, output grid, normalisation, templates)."""
        return self.pipeline.spec

    @property
    def config(self) -> DecodeConfig:
        return self.pipeline.config

    def __call__(self, image_rgb: np.ndarray, boxes=None, config: DecodeConfig | None = None,
                 intrinsics=None, stamp_ns: int | None = None) -> FrameResult:
        """Keypoints and orientations of every box in one RGB uint8 (H, W, 3) image (see the module doc);
        ``intrinsics`` (a ``PinholeIntrinsics`` or 3 x 3 K of the image) switches to perspective-correct crops;
        ``stamp_ns``: the image time in nanoseconds for the tracks (None: the monotonic clock)."""
        frame = self.pipeline.process(image_rgb, boxes, config, intrinsics)
        return self.refiner.refine(frame, boxes, stamp_ns)
