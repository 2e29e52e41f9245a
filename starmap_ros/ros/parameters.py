"""The node's parameters: names, defaults, descriptions, ranges, and the validated settings they make.

``PARAMETERS`` is the single list the node declares and ``config/starmap.yaml`` mirrors (a test checks they
agree). Structural parameters (model, input size, threads, topics' types, synchroniser, camera model) are
read-only; the decode and output parameters may change at run time and apply from the next frame, as do the
refiner's (``min_confidence``, ``temporal_filter``, ``track_timeout``, ``filter_*``: ``refine_config``;
``frame_refiner`` builds the one ``runtime.refine.FrameRefiner`` that the node and ``starmap-bag run`` share).

ROS parameters have no "None" and YAML cannot type an empty list, so: ``keypoint_id_max_distance`` 0 and
``max_peaks`` 0 mean "no limit"; ``class_names`` and ``object_sizes`` are comma-separated strings.

Precision: ``precision`` fp32 loads ``model_path``; int8 loads ``int8_model_path``, by default the FP32 file's
static INT8 sibling ``<name>_int8.onnx`` (``int8_sibling``; written by ``python -m training.quantize``). INT8
pays on the heavy presets (about 2.5x on the paper preset here) and little on the small ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from starmap_ros.core.depth_refine import DEPTH_WEIGHT, REFINE_MAX_DEG
from starmap_ros.core.so3_filter import FilterConfig
from starmap_ros.core.viewpoint import METHODS
from starmap_ros.runtime.package_files import resolve_model_path
from starmap_ros.runtime.pipeline import DecodeConfig
from starmap_ros.runtime.refine import TEMPORAL_FILTERS, FrameRefiner, RefineConfig

DETECTIONS_TYPES = ("vision_msgs", "box_table", "none")
IMAGE_TRANSPORTS = ("raw", "compressed")
PRECISIONS = ("fp32", "int8")
INT8_SUFFIX = "_int8.onnx"
_FILTER = FilterConfig()  # the filter parameters' defaults are core.so3_filter's


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter. ``limits`` (low, high) become a FloatingPointRange / IntegerRange;
    ``choices`` are checked by the node's set-parameters callback."""

    name: str
    default: object
    description: str
    read_only: bool = False
    limits: tuple | None = None
    choices: tuple | None = None


PARAMETERS: tuple[ParamSpec, ...] = (
    ParamSpec("model_path", "", "StarMap ONNX model file; empty = the shipped models/starmap_default.onnx "
              "(next to the module or in share/starmap_ros)", read_only=True),
    ParamSpec("precision", "fp32", "model precision: fp32 (model_path) or int8 (int8_model_path: static "
              "INT8, faster on the heavy presets)", read_only=True, choices=PRECISIONS),
    ParamSpec("int8_model_path", "", "INT8 model for precision int8; empty = model_path's file with the "
              "suffix _int8.onnx (models/starmap_default_int8.onnx for the shipped model)", read_only=True),
    ParamSpec("input_size", 0, "crop side in pixels; 0 = the model's, otherwise it must equal the model's",
              read_only=True, limits=(0, 2048)),
    ParamSpec("threads", 2, "ONNX Runtime intra-op threads", read_only=True, limits=(1, 64)),
    ParamSpec("flip_test", False, "also run each crop mirrored left-right and average the two outputs "
              "(test-time augmentation: a few points of Acc@pi/6 for about 2x the model time)", read_only=True),
    ParamSpec("detections_type", "vision_msgs", "type of the 'detections' topic: vision_msgs "
              "(Detection2DArray), box_table (PointCloud2 box table) or none (the whole image is one object)",
              read_only=True, choices=DETECTIONS_TYPES),
    ParamSpec("sync_slop", 0.05, "largest image/detections stamp difference paired, seconds (0 = exact)",
              read_only=True, limits=(0.0, 10.0)),
    ParamSpec("sync_queue_size", 10, "images and detection sets kept while waiting for a partner",
              read_only=True, limits=(1, 1000)),
    ParamSpec("image_transport", "raw", "image input: raw (sensor_msgs/Image on 'image') or compressed "
              "(sensor_msgs/CompressedImage, JPEG or PNG, on '<image>/compressed')", read_only=True,
              choices=IMAGE_TRANSPORTS),
    ParamSpec("use_camera_info", False, "subscribe 'camera_info': perspective-correct crops (orientations right "
              "away from the image centre) and the pose position ray; without it a pinhole with focal length = "
              "image width and the principal point at the image centre", read_only=True),
    ParamSpec("assumed_hfov_deg", 0.0, "without camera_info: horizontal field of view (degrees) of an assumed "
              "distortion-free pinhole for perspective-correct crops; 0 = off (affine crops, orientation error "
              "away from the image centre)", limits=(0.0, 179.0)),
    ParamSpec("diagnostics_period", 1.0, "seconds between /diagnostics messages", read_only=True,
              limits=(0.1, 60.0)),
    ParamSpec("peak_threshold", 0.05, "starmap value a keypoint peak must exceed", limits=(0.0, 1.0)),
    ParamSpec("crop_scale", 1.5, "crop side / longer box side", limits=(1.0, 4.0)),
    ParamSpec("max_detections", 20, "boxes processed per frame (the highest scores)", limits=(1, 200)),
    ParamSpec("min_box_size", 4.0, "boxes whose longer side is below this many pixels are rejected",
              limits=(0.0, 10000.0)),
    ParamSpec("min_keypoints", 3, "keypoints needed for an orientation", limits=(3, 100)),
    ParamSpec("solver", "depth", "viewpoint solver: depth (similarity with the depth channel) or pnp "
              "(weak-perspective, depth ignored)", choices=METHODS),
    ParamSpec("depth_weight", DEPTH_WEIGHT, "depth solver: weight of the depth residual relative to u and v in "
              "its refinement; 1 = the paper's closed-form similarity fit alone", limits=(0.01, 1.0)),
    ParamSpec("refine_max_deg", REFINE_MAX_DEG, "depth solver: degrees the refined rotation may move from the "
              "closed-form one (further: the closed-form one is kept); 0 = no refinement", limits=(0.0, 180.0)),
    ParamSpec("keypoint_id_max_distance", 0.0, "canonical-unit cut-off for template keypoint ids; 0 = none",
              limits=(0.0, 10.0)),
    ParamSpec("max_peaks", 0, "keep only the highest peaks per object; 0 = all", limits=(0, 1000)),
    ParamSpec("class_names", "", "comma-separated category names for integer class ids (id i -> i-th name); "
              "empty = class ids are category names"),
    ParamSpec("object_sizes", "", "comma-separated category=metres (largest object side) for a metric pose "
              "position with use_camera_info; empty = positions at unit depth"),
    ParamSpec("publish_markers", False, "build ~/markers even without subscribers"),
    ParamSpec("publish_debug_image", False, "build ~/debug_image even without subscribers"),
    ParamSpec("publish_tf", False, "publish one TF frame per object on /tf (tf2_msgs/TFMessage), named "
              "<tf_prefix><category>_<id or index>, child of the image's frame", read_only=True),
    ParamSpec("tf_prefix", "starmap_", "prefix of the per-object TF frame names (publish_tf)"),
    ParamSpec("confidence_path", "", "orientation-confidence model JSON (python -m training.calibrate); empty = "
              "<model stem>.confidence.json beside the loaded model, or none (scores fall back to the mean peak "
              "score, no rotation covariance)", read_only=True),
    ParamSpec("min_confidence", 0.0, "estimates whose orientation confidence (P(error < 30 deg)) is below this "
              "become 'no estimate' in every output; 0 = nothing hidden (needs a confidence model)",
              limits=(0.0, 1.0)),
    ParamSpec("temporal_filter", "none", "orientation smoothing over frames: none (raw) or so3 (per-track "
              "confidence-weighted SO(3) filter with jump gating; tracks by detection id, else box overlap)",
              choices=TEMPORAL_FILTERS),
    ParamSpec("track_timeout", _FILTER.track_timeout, "seconds (image stamps) without a detection after which a "
              "track is dropped", limits=(0.01, 3600.0)),
    ParamSpec("filter_gain", _FILTER.gain, "so3 filter: fraction of the way toward a confidence-1 measurement per "
              "frame (1 = no smoothing)", limits=(0.01, 1.0)),
    ParamSpec("filter_gate_deg", round(math.degrees(_FILTER.gate_angle), 6), "so3 filter: degrees; a measurement "
              "further than this from the filtered orientation is held back as an outlier (a front/back flip)",
              limits=(1.0, 180.0)),
    ParamSpec("filter_jump_frames", _FILTER.jump_frames, "so3 filter: consecutive held-back, mutually consistent "
              "measurements after which the jump is accepted (the object really turned)", limits=(1, 1000)),
    ParamSpec("filter_follow_deg", round(math.degrees(_FILTER.follow_angle or 0.0), 6), "so3 filter: degrees; the "
              "filtered orientation follows a measurement this far away fully (the gain rises with the square of "
              "the change, so motion is followed and noise smoothed); 0 = off, the fixed filter_gain",
              limits=(0.0, 180.0)),
    ParamSpec("filter_velocity_gain", _FILTER.velocity_gain, "so3 filter: fraction of each correction (per second "
              "of the image stamps) added to the track's angular-velocity estimate, which predicts the next "
              "orientation, so a steady turn or a moving camera is followed without lag; 0 = off",
              limits=(0.0, 0.99)),
)

PARAMETER_NAMES = tuple(p.name for p in PARAMETERS)
RUNTIME_PARAMETERS = tuple(p.name for p in PARAMETERS if not p.read_only)
SPECS = {p.name: p for p in PARAMETERS}


def parse_class_names(text: str) -> dict[str, str]:
    """"chair,car" -> {"0": "chair", "1": "car"} (empty entries keep the id as the name)."""
    names = [part.strip() for part in str(text).split(",")] if str(text).strip() else []
    return {str(i): name for i, name in enumerate(names) if name}


def parse_object_sizes(text: str) -> dict[str, float]:
    """"car=4.2, chair=0.9" -> {"car": 4.2, "chair": 0.9}; raises ValueError naming a bad entry."""
    sizes = {}
    for part in (p.strip() for p in str(text).split(",")):
        if not part:
            continue
        name, sep, value = part.partition("=")
        try:
            size = float(value)
        except ValueError:
            size = math.nan
        if not sep or not name.strip() or not (math.isfinite(size) and size > 0):
            raise ValueError(f"object_sizes entry '{part}' must be category=metres with metres > 0")
        sizes[name.strip()] = size
    return sizes


@dataclass(frozen=True)
class NodeSettings:
    """All parameter values, checked. Build with ``from_values``; ``decode_config`` is the pipeline's part."""

    model_path: str
    precision: str
    int8_model_path: str
    input_size: int
    threads: int
    flip_test: bool
    detections_type: str
    sync_slop: float
    sync_queue_size: int
    image_transport: str
    use_camera_info: bool
    assumed_hfov_deg: float
    diagnostics_period: float
    peak_threshold: float
    crop_scale: float
    max_detections: int
    min_box_size: float
    min_keypoints: int
    solver: str
    depth_weight: float
    refine_max_deg: float
    keypoint_id_max_distance: float
    max_peaks: int
    class_names: str
    object_sizes: str
    publish_markers: bool
    publish_debug_image: bool
    publish_tf: bool
    tf_prefix: str
    confidence_path: str
    min_confidence: float
    temporal_filter: str
    track_timeout: float
    filter_gain: float
    filter_gate_deg: float
    filter_jump_frames: int
    filter_follow_deg: float
    filter_velocity_gain: float

    @classmethod
    def from_values(cls, values: dict) -> NodeSettings:
        """Settings from a name -> value dict (every parameter); raises ValueError naming the bad one."""
        missing = [name for name in PARAMETER_NAMES if name not in values]
        if missing:
            raise ValueError(f"parameters missing: {missing}")
        for spec in PARAMETERS:
            _check_value(spec, values[spec.name])
        settings = cls(**{f.name: values[f.name] for f in fields(cls)})
        settings.decode_config()
        settings.refine_config()
        parse_object_sizes(settings.object_sizes)
        return settings

    def with_values(self, changes: dict) -> NodeSettings:
        """A checked copy with some parameters changed."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return NodeSettings.from_values(values)

    def decode_config(self) -> DecodeConfig:
        return DecodeConfig(
            peak_threshold=float(self.peak_threshold), crop_scale=float(self.crop_scale),
            max_detections=int(self.max_detections), min_box_size=float(self.min_box_size),
            min_keypoints=int(self.min_keypoints), solver=str(self.solver),
            depth_weight=float(self.depth_weight), refine_max_deg=float(self.refine_max_deg),
            keypoint_id_max_distance=float(self.keypoint_id_max_distance) or None,
            max_peaks=int(self.max_peaks) or None)

    def refine_config(self) -> RefineConfig:
        """The ``runtime.refine`` settings: temporal filter, min_confidence and the SO(3) filter / tracker
        (``filter_gate_deg`` in degrees here, radians in ``FilterConfig``)."""
        return RefineConfig(
            temporal_filter=str(self.temporal_filter), min_confidence=float(self.min_confidence),
            filter=FilterConfig(gain=float(self.filter_gain), gate_angle=math.radians(float(self.filter_gate_deg)),
                                jump_frames=int(self.filter_jump_frames), track_timeout=float(self.track_timeout),
                                min_iou=_FILTER.min_iou,
                                follow_angle=math.radians(float(self.filter_follow_deg)) or None,
                                velocity_gain=float(self.filter_velocity_gain)))

    def model_file(self) -> Path:
        """The model file to load for ``precision`` (see the module docstring); FileNotFoundError naming the
        parameter and the fix when it does not exist."""
        if self.precision != "int8":
            return resolve_model_path(self.model_path)
        if self.int8_model_path:
            return resolve_model_path(self.int8_model_path)
        fp32 = resolve_model_path(self.model_path)
        int8 = int8_sibling(fp32)
        if not int8.is_file():
            raise FileNotFoundError(f"precision is int8 but {int8} (the INT8 sibling of {fp32}) does not "
                                    f"exist: write it with `python -m training.quantize --model {fp32} "
                                    f"--data DIR --out {int8}`, set int8_model_path, or set precision to "
                                    f"fp32")
        return int8

    @property
    def class_name_map(self) -> dict[str, str]:
        return parse_class_names(self.class_names)

    @property
    def object_size_map(self) -> dict[str, float]:
        return parse_object_sizes(self.object_sizes)


def frame_refiner(settings: NodeSettings, model_path=None) -> FrameRefiner:
    """The ``FrameRefiner`` of the node and of ``starmap-bag run`` (one code path): ``settings.refine_config()``
    and the confidence model of ``confidence_path``, else the JSON beside ``model_path`` (the loaded ONNX file;
    None for an injected runner), else none. ValueError naming ``confidence_path`` when that file is missing or
    not a confidence model."""
    try:
        return FrameRefiner.for_model(model_path, settings.refine_config(), settings.confidence_path or None)
    except ValueError as error:
        raise ValueError(f"parameter confidence_path = '{settings.confidence_path}' (empty = the JSON beside the "
                         f"model {model_path}): {error}") from error


def int8_sibling(model_path) -> Path:
    """The INT8 file that goes with an FP32 model: ``name.onnx`` -> ``name_int8.onnx`` (same folder)."""
    path = Path(model_path)
    stem = path.name[:-len(".onnx")] if path.name.endswith(".onnx") else path.name
    return path.with_name(stem + INT8_SUFFIX)


def _check_value(spec: ParamSpec, value) -> None:
    kind = type(spec.default)
    ok_type = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        ok_type = True
    if not ok_type:
        raise ValueError(f"parameter '{spec.name}' must be a {kind.__name__}, got {value!r}")
    if spec.limits is not None and not (spec.limits[0] <= value <= spec.limits[1]):
        raise ValueError(f"parameter '{spec.name}' = {value} is outside [{spec.limits[0]}, {spec.limits[1]}]")
    if spec.choices is not None and value not in spec.choices:
        raise ValueError(f"parameter '{spec.name}' = {value!r} must be one of {list(spec.choices)}")


def descriptor_for(spec: ParamSpec):
    """The rcl_interfaces ParameterDescriptor of a ParamSpec (description, range, read-only, choices text)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

    types = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
             float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
    descriptor = ParameterDescriptor(name=spec.name, type=types[type(spec.default)],
                                     description=spec.description, read_only=spec.read_only)
    if spec.choices is not None:
        descriptor.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.limits is not None and isinstance(spec.default, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(spec.limits[0]),
                                                              to_value=float(spec.limits[1]), step=0.0)]
    elif spec.limits is not None:
        descriptor.integer_range = [IntegerRange(from_value=int(spec.limits[0]), to_value=int(spec.limits[1]),
                                                 step=1)]
    return descriptor


def declare_parameters(node) -> NodeSettings:
    """Declare every parameter on an rclpy node and return the checked settings (ValueError if invalid)."""
    values = {}
    for spec in PARAMETERS:
        parameter = node.declare_parameter(spec.name, spec.default, descriptor_for(spec))
        values[spec.name] = parameter.value
    return NodeSettings.from_values(values)
