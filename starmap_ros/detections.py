"""Detection boxes from messages, and the checks that decide which boxes the pipeline may crop.

Two inputs give boxes: vision_msgs/msg/Detection2DArray (rclpy or rosbags messages, read by attribute) and
the box-table PointCloud2 of DESIGN.md (fields x_min, y_min, x_max, y_max, score, class_id). Both become a
``Boxes``: corners (x_min, y_min, x_max, y_max) in image pixels (0-based, x = column, pixel centres at
integers, so the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5]), scores and string class ids.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starmap_ros.crop import whole_image_box
from starmap_ros.pointcloud import pointcloud2_to_structured, require_fields

DROP_REASONS = ("non_finite", "non_positive_size", "outside_image", "too_small", "over_max_detections")
BOX_TABLE_FIELDS = ("x_min", "y_min", "x_max", "y_max")


@dataclass(frozen=True)
class Boxes:
    """N detection boxes. xyxy (N, 4) float64 image px; scores (N,) float64; class_ids tuple of N str.

    The arrays are stored read-only copies, so a ``Boxes`` cannot change after it is built.
    """

    xyxy: np.ndarray
    scores: np.ndarray
    class_ids: tuple

    def __post_init__(self):
        xyxy = np.array(self.xyxy, dtype=np.float64)
        xyxy = xyxy.reshape(-1, 4) if xyxy.size else np.zeros((0, 4))
        scores = np.array(self.scores, dtype=np.float64).reshape(-1)
        class_ids = tuple(str(c) for c in self.class_ids)
        if not (xyxy.shape[0] == scores.shape[0] == len(class_ids)):
            raise ValueError(f"Boxes needs as many scores ({scores.shape[0]}) and class_ids "
                             f"({len(class_ids)}) as boxes ({xyxy.shape[0]})")
        xyxy.flags.writeable = False
        scores.flags.writeable = False
        object.__setattr__(self, "xyxy", xyxy)
        object.__setattr__(self, "scores", scores)
        object.__setattr__(self, "class_ids", class_ids)

    def __len__(self) -> int:
        return int(self.xyxy.shape[0])

    @classmethod
    def empty(cls) -> Boxes:
        return cls(np.zeros((0, 4)), np.zeros(0), ())

    @classmethod
    def whole_image(cls, image_shape, class_id: str = "") -> Boxes:
        """One box covering an (H, W, ...) image with score 1, for whole-image mode."""
        return cls(whole_image_box(image_shape)[None, :], np.ones(1), (class_id,))

    def subset(self, indices) -> Boxes:
        """The boxes at ``indices`` (in that order)."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        return Boxes(self.xyxy[idx], self.scores[idx], tuple(self.class_ids[i] for i in idx))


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
    detection without results gets score 1.0 and class id "". Rotated boxes become their axis-aligned
    enclosing box. Values are not checked here: run ``validate_boxes``.
    """
    if not hasattr(msg, "detections"):
        raise ValueError(f"expected a vision_msgs/msg/Detection2DArray, got {type(msg).__name__} "
                         "without 'detections' (set detections_type to match the topic)")
    corners, scores, class_ids = [], [], []
    for i, detection in enumerate(msg.detections):
        try:
            corners.append(_box_corners(detection.bbox))
            score, class_id = _best_hypothesis(detection.results)
        except AttributeError as exc:
            raise ValueError(f"detection {i} does not have the vision_msgs 4.x (Humble/Jazzy) layout "
                             f"bbox.center.position.x/.y, bbox.size_x/.size_y, results[].hypothesis: {exc}"
                             ) from exc
        scores.append(score)
        class_ids.append(class_id)
    if not corners:
        return Boxes.empty()
    return Boxes(np.array(corners), np.array(scores), tuple(class_ids))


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
    class_ids = tuple(str(int(c)) for c in table["class_id"]) if "class_id" in names else ("",) * n
    return Boxes(xyxy if n else np.zeros((0, 4)), scores, class_ids)


def _check_limits(image_shape, min_size, max_detections) -> tuple[int, int]:
    if len(image_shape) < 2 or int(image_shape[0]) <= 0 or int(image_shape[1]) <= 0:
        raise ValueError(f"image_shape must be (H, W, ...) with H, W > 0, got {tuple(image_shape)}")
    if not (math.isfinite(min_size) and min_size >= 0):
        raise ValueError(f"min_size must be a finite number of pixels >= 0, got {min_size}")
    if max_detections is not None and int(max_detections) < 1:
        raise ValueError(f"max_detections must be >= 1 or None (no limit), got {max_detections}")
    return int(image_shape[0]), int(image_shape[1])


def _rejection_reasons(boxes: Boxes, height: int, width: int, min_size: float) -> list[str | None]:
    """Per box the first failed check of DROP_REASONS (except the count limit), or None if it passes."""
    reasons = []
    for (x0, y0, x1, y1), score in zip(boxes.xyxy, boxes.scores):
        if not (np.isfinite([x0, y0, x1, y1]).all() and math.isfinite(score)):
            reasons.append("non_finite")
        elif x1 <= x0 or y1 <= y0:
            reasons.append("non_positive_size")
        elif x1 <= -0.5 or y1 <= -0.5 or x0 >= width - 0.5 or y0 >= height - 0.5:
            reasons.append("outside_image")
        elif max(min(x1, width - 0.5) - max(x0, -0.5), min(y1, height - 0.5) - max(y0, -0.5)) < min_size:
            reasons.append("too_small")
        else:
            reasons.append(None)
    return reasons


def box_drop_reasons(boxes: Boxes, image_shape, min_size: float = 0.0, max_detections: int | None = None
                     ) -> tuple[str | None, ...]:
    """Per box, the reason ``validate_boxes`` drops it (one of DROP_REASONS) or None when it is kept."""
    height, width = _check_limits(image_shape, float(min_size), max_detections)
    reasons = _rejection_reasons(boxes, height, width, float(min_size))
    valid = [i for i, reason in enumerate(reasons) if reason is None]
    if max_detections is not None and len(valid) > int(max_detections):
        # stable sort by descending score: equal scores keep input order
        ranked = sorted(valid, key=lambda i: -boxes.scores[i])
        for i in ranked[int(max_detections):]:
            reasons[i] = "over_max_detections"
    return tuple(reasons)


def validate_boxes(boxes: Boxes, image_shape, min_size: float = 0.0, max_detections: int | None = None
                   ) -> tuple[Boxes, np.ndarray, dict[str, int]]:
    """Keep the boxes the pipeline can crop; returns (kept Boxes, kept indices into ``boxes``, dropped).

    A box is dropped, for the first reason that applies: "non_finite" (NaN/inf corner or score),
    "non_positive_size" (x_max <= x_min or y_max <= y_min), "outside_image" (no overlap with the image
    [-0.5, W - 0.5] x [-0.5, H - 0.5]), "too_small" (the longer side of its part inside the image is below
    ``min_size`` px), "over_max_detections" (beyond the ``max_detections`` highest-scoring valid boxes; ties
    keep the earlier box). Kept boxes stay in input order. ``dropped`` maps every reason to its count.
    ``box_drop_reasons`` gives the same decision per box.
    """
    reasons = box_drop_reasons(boxes, image_shape, min_size, max_detections)
    dropped = {reason: 0 for reason in DROP_REASONS}
    for reason in reasons:
        if reason is not None:
            dropped[reason] += 1
    kept = np.array([i for i, reason in enumerate(reasons) if reason is None], dtype=np.int64)
    return boxes.subset(kept), kept, dropped
