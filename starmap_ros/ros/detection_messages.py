"""Detection boxes from messages: Detection2DArray and the box-table PointCloud2 become ``core.boxes.Boxes``.

Two inputs give boxes: vision_msgs/msg/Detection2DArray (rclpy or rosbags messages, read by attribute) and
the box-table PointCloud2 of DESIGN.md (fields x_min, y_min, x_max, y_max, score, class_id). Both become a
``Boxes``: corners (x_min, y_min, x_max, y_max) in image pixels (0-based, x = column, pixel centres at
integers, so the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5]), scores, string class ids and detection ids
(``Detection2D.id``; the box table has no ids, so its boxes get "").
"""

from __future__ import annotations

import math

import numpy as np

from starmap_ros.core.boxes import Boxes
from starmap_ros.ros.pointcloud import PointCloudError, pointcloud2_to_structured, require_fields

BOX_TABLE_FIELDS = ("x_min", "y_min", "x_max", "y_max")


def _best_hypothesis(results) -> tuple[float, str]:
    """(score, class_id) of the highest-scoring hypothesis; (1.0, "") for a detection without results.

    NaN scores lose against any number; a detection whose only scores are NaN keeps NaN (and is then
    dropped as "non_finite" by ``validate_boxes``).
    """
    best = None
    for result in results:
        hypothesis = getattr(result, "hypothesis", result)
        candidate = (float(hypothesis.score), str(hypothesis.class_id))
        if best is None or candidate[0] > best[0] or (math.isnan(best[0]) and not math.isnan(candidate[0])):
            best = candidate
    return (1.0, "") if best is None else best


def _box_corners(bbox) -> tuple[float, float, float, float]:
    """Axis-aligned corners of a BoundingBox2D; a rotated box (theta != 0) gives its enclosing box."""
    cx, cy = float(bbox.center.position.x), float(bbox.center.position.y)
    half_w, half_h = float(bbox.size_x) / 2.0, float(bbox.size_y) / 2.0
    theta = float(bbox.center.theta)
    if theta != 0.0 and math.isfinite(theta):
        cos_t, sin_t = abs(math.cos(theta)), abs(math.sin(theta))
        half_w, half_h = half_w * cos_t + half_h * sin_t, half_w * sin_t + half_h * cos_t
    return cx - half_w, cy - half_h, cx + half_w, cy + half_h


def boxes_from_detection2d_array(msg) -> Boxes:
    """Boxes of a vision_msgs/msg/Detection2DArray (Jazzy layout), in message order.

    Each detection's score and class id are those of its best hypothesis (results[j].hypothesis); a
    detection without results gets score 1.0 and class id "". ``Boxes.ids`` are the detections' ``id``
    strings. Rotated boxes become their axis-aligned enclosing box. Values are not checked here (NaN or
    negative sizes, repeated ids): run ``validate_boxes``.
    """
    if not hasattr(msg, "detections"):
        raise ValueError(f"expected a vision_msgs/msg/Detection2DArray, got {type(msg).__name__} "
                         "without 'detections' (set detections_type to match the topic)")
    corners, scores, class_ids, ids = [], [], [], []
    for i, detection in enumerate(msg.detections):
        try:
            corners.append(_box_corners(detection.bbox))
            score, class_id = _best_hypothesis(detection.results)
            ids.append(str(getattr(detection, "id", "")))  # a message without ids has none to check
        except AttributeError as exc:
            raise ValueError(f"detection {i} does not have the vision_msgs 4.x (Humble/Jazzy) layout "
                             f"bbox.center.position.x/.y, bbox.size_x/.size_y, results[].hypothesis: {exc}"
                             ) from exc
        scores.append(score)
        class_ids.append(class_id)
    if not corners:
        return Boxes.empty()
    return Boxes(np.array(corners), np.array(scores), tuple(class_ids), tuple(ids))


def boxes_from_box_table(msg) -> Boxes:
    """Boxes of a box-table sensor_msgs/PointCloud2 (one point per box), in point order.

    Needs the fields x_min, y_min, x_max, y_max (any numeric type); score defaults to 1.0 and class_id
    (an integer, turned into its decimal string) to "" when the cloud has no such field.
    """
    table = pointcloud2_to_structured(msg).reshape(-1)
    require_fields(table, BOX_TABLE_FIELDS, "box-table PointCloud2")
    n = table.shape[0]
    xyxy = np.stack([table[name].astype(np.float64) for name in BOX_TABLE_FIELDS], axis=1) if n else None
    names = table.dtype.names
    scores = table["score"].astype(np.float64) if "score" in names else np.ones(n)
    class_ids = _class_id_strings(table["class_id"]) if "class_id" in names else ("",) * n
    return Boxes(xyxy if n else np.zeros((0, 4)), scores, class_ids)


def _class_id_strings(column: np.ndarray) -> tuple[str, ...]:
    """Decimal strings of a box table's class_id column; a float column must hold finite whole numbers."""
    values = np.asarray(column)
    if values.dtype.kind == "f" and not (np.isfinite(values).all() and (values == np.round(values)).all()):
        raise PointCloudError("box-table PointCloud2 field 'class_id' holds NaN, infinite or fractional values: "
                              "publish class_id as int32 whole numbers")
    return tuple(str(int(c)) for c in values)
