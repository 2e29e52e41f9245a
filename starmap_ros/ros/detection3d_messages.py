"""Pipeline results -> vision_msgs/msg/Detection3DArray (the node's ``~/detections``), rclpy or rosbags messages.

One Detection3D per input detection, in input order (rejected boxes included), each with the detection's
header (the image's), its ``id`` (``Boxes.ids``, the input Detection2D's id; "" for the box table or the whole
image) and one hypothesis:

- ``results[0].hypothesis.class_id``: the input detection's class id (not the template category).
- ``results[0].hypothesis.score``: the orientation confidence of the object (the caller's ``confidence``, else
  ``ObjectResult.confidence`` as ``runtime.refine.FrameRefiner`` set it: the calibrated probability that the
  orientation error is below 30 degrees), else, without a confidence model, the mean peak score (starmap
  value, 0-1) of the keypoints the viewpoint was solved from; 0.0 for an object without an estimate (also
  one hidden by ``min_confidence``).
- ``results[0].pose`` and ``bbox.center``: the pose in the image's optical frame (x right, y down, z
  forward). Position as ``result_messages.object_position`` (box-centre ray, metres with metric depth, else
  at unit depth; (0, 0, 0) for a box whose corners are not finite); orientation = ``ObjectResult.quaternion``
  (canonical frame -> optical frame, x, y, z, w). An object without an estimate gets the identity quaternion
  with its rotation marked unknown in the covariance (below), instead of ``~/poses``' zero quaternion,
  because a Detection3D consumer reads a pose and must get a valid rotation.
- covariance (6 x 6, row-major; order x, y, z, rotation about x, y, z; m² and rad²), REP 145 style where -1
  means unknown: the position block has -1 on its diagonal (the pipeline estimates no position
  uncertainty); the rotation block is the caller's ``covariance`` for the object (else
  ``ObjectResult.rotation_covariance``, the refiner's) when given and finite, else -1 on its diagonal (always
  for an object without an estimate). Off-diagonal entries of an unknown block
  are 0.
- ``bbox.size``: the category's size from ``object_sizes`` (metres; a cube: x = y = z = the size) when known,
  else zeros (unknown extent). The size is in metres even where the position is at unit depth (no
  calibrated camera), so trust ``bbox`` as a metric box only with camera_info.

``types`` selects the message classes: None for rclpy's (``vision_msgs.msg``, ``geometry_msgs.msg``), or a
rosbags typestore's ``types`` with vision_msgs registered (``vision_msgs_types.register_vision_msgs``); the
same code builds both, as ``image_codec.build_message`` does for images.
"""

from __future__ import annotations

import importlib
import math

import numpy as np

from starmap_ros.core.boxes import Boxes
from starmap_ros.ros.image_codec import is_rosbags_type
from starmap_ros.ros.result_messages import PinholeCamera, object_position
from starmap_ros.runtime.results import FrameResult, ObjectResult

UNKNOWN_VARIANCE = -1.0
IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)
_TYPE_NAMES = ("vision_msgs/msg/Detection3DArray", "vision_msgs/msg/Detection3D",
               "vision_msgs/msg/ObjectHypothesisWithPose", "vision_msgs/msg/ObjectHypothesis",
               "vision_msgs/msg/BoundingBox3D", "geometry_msgs/msg/PoseWithCovariance", "geometry_msgs/msg/Pose",
               "geometry_msgs/msg/Point", "geometry_msgs/msg/Quaternion", "geometry_msgs/msg/Vector3")


def message_classes(types=None) -> dict:
    """{"Detection3D": class, ...} from a rosbags ``typestore.types`` or, for None, rclpy's packages."""
    if types is not None:
        missing = [name for name in _TYPE_NAMES if name not in types]
        if missing:
            raise ValueError(f"the typestore lacks {missing}: register vision_msgs first "
                             "(starmap_ros.ros.vision_msgs_types.register_vision_msgs(typestore))")
        return {name.rsplit("/", 1)[1]: types[name] for name in _TYPE_NAMES}
    classes = {}
    for name in _TYPE_NAMES:
        package, _, short = name.split("/")
        try:
            classes[short] = getattr(importlib.import_module(f"{package}.msg"), short)
        except ImportError as exc:
            raise ImportError(f"cannot build {name}: {exc}; run `make vision-msgs` (pip installs) or source "
                              "a ROS install with vision_msgs") from exc
    return classes


def pose_covariance(rotation_covariance=None) -> np.ndarray:
    """(36,) float64 row-major 6 x 6 covariance: position block -1 diagonal (unknown); rotation block the
    given (3, 3) rad² matrix when it is finite, else -1 diagonal."""
    cov = np.zeros((6, 6))
    cov[0, 0] = cov[1, 1] = cov[2, 2] = UNKNOWN_VARIANCE
    rotation = None if rotation_covariance is None else np.asarray(rotation_covariance, dtype=np.float64)
    if rotation is not None and rotation.shape != (3, 3):
        raise ValueError(f"a rotation covariance must be 3 x 3 (rad², about the optical x, y, z axes), got "
                         f"shape {rotation.shape}")
    if rotation is not None and np.isfinite(rotation).all():
        cov[3:, 3:] = rotation
    else:
        cov[3, 3] = cov[4, 4] = cov[5, 5] = UNKNOWN_VARIANCE
    return cov.reshape(-1)


def _per_object(values, objects: list[ObjectResult], field: str, what: str) -> list:
    """One value per detection index: the caller's ``values``, else each object's own ``field``."""
    n = len(objects)
    if values is None:
        own = [None] * n
        for obj in objects:
            if 0 <= obj.detection_index < n:
                own[obj.detection_index] = getattr(obj, field)
        return own
    values = list(values)
    if len(values) != n:
        raise ValueError(f"{what} needs one entry per input detection ({n}), got {len(values)}")
    return values


def detection_score(obj: ObjectResult, confidence: float | None = None) -> float:
    """The hypothesis score of one object (module doc): confidence, else mean peak score; 0 without estimate."""
    if not obj.has_estimate:
        return 0.0
    if confidence is not None and math.isfinite(float(confidence)):
        return float(confidence)
    scores = np.asarray(obj.keypoint_scores, dtype=np.float64)
    return float(scores.mean()) if scores.size else 0.0


def _position(obj: ObjectResult, camera: PinholeCamera, size: float | None) -> np.ndarray:
    position = object_position(obj, camera, size)
    return position if np.isfinite(position).all() else np.zeros(3)


def _detection(classes, header, obj: ObjectResult, detection_id: str, camera, sizes, confidence, rotation_cov):
    size = (sizes or {}).get(obj.category)
    position = _position(obj, camera, size)
    quaternion = obj.quaternion if obj.has_estimate else IDENTITY_QUATERNION

    def pose():  # one Pose per field: rclpy and rosbags messages then own their members
        x, y, z, w = (float(q) for q in quaternion)
        return classes["Pose"](position=classes["Point"](x=float(position[0]), y=float(position[1]),
                                                         z=float(position[2])),
                               orientation=classes["Quaternion"](x=x, y=y, z=z, w=w))

    covariance = pose_covariance(rotation_cov if obj.has_estimate else None)
    hypothesis = classes["ObjectHypothesisWithPose"](
        hypothesis=classes["ObjectHypothesis"](class_id=str(obj.class_id),
                                               score=detection_score(obj, confidence)),
        pose=classes["PoseWithCovariance"](pose=pose(), covariance=covariance))
    extent = float(size) if size else 0.0
    bbox = classes["BoundingBox3D"](center=pose(), size=classes["Vector3"](x=extent, y=extent, z=extent))
    return classes["Detection3D"](header=header, results=[hypothesis], bbox=bbox, id=str(detection_id))


def detection3d_array_message(frame: FrameResult, boxes: Boxes | None, header, camera: PinholeCamera,
                              sizes: dict | None = None, confidence=None, covariance=None, types=None):
    """vision_msgs/Detection3DArray of a frame (module doc for every field).

    boxes: the Boxes given to the pipeline for this frame (for the ids; None = no ids, e.g. whole-image
    mode); camera: the image's PinholeCamera; sizes: category -> size in metres (``object_sizes``);
    confidence: one orientation confidence per input detection (None: each object's ``confidence``; None or
    NaN entries: the mean peak score); covariance: one (3, 3) rotation covariance per input detection (rad²,
    about the optical x, y, z axes; None: each object's ``rotation_covariance``; None or non-finite entries:
    unknown); types: None for rclpy, a rosbags typestore's ``types``.
    """
    n = len(frame.objects)
    if boxes is not None and len(boxes) != n:
        raise ValueError(f"boxes has {len(boxes)} detections but the frame {n} objects: pass the Boxes the "
                         "pipeline processed for this frame")
    if types is None and is_rosbags_type(header):
        raise ValueError("a rosbags header needs types= (the typestore's types) to build rosbags messages")
    classes = message_classes(types)
    ids = boxes.ids if boxes is not None else ("",) * n
    confidences = _per_object(confidence, frame.objects, "confidence", "confidence")
    covariances = _per_object(covariance, frame.objects, "rotation_covariance", "covariance")
    detections = [_detection(classes, header, obj, ids[obj.detection_index], camera, sizes,
                             confidences[obj.detection_index], covariances[obj.detection_index])
                  for obj in frame.objects]
    return classes["Detection3DArray"](header=header, detections=detections)
