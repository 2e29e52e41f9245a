"""Detection boxes and the one set of rules that decides which boxes can be cropped.

A ``Boxes`` holds corners (x_min, y_min, x_max, y_max) in image pixels (0-based, x = column, pixel centres at
integers, so an H x W image spans [-0.5, W - 0.5] x [-0.5, H - 0.5]), scores, string class ids and string
detection ids (the detector's ``Detection2D.id``; "" = none). Message
parsing (vision_msgs, the box-table PointCloud2) lives in ``starmap_ros.ros.detection_messages``; everything
here is plain numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: In the order they are applied: a box is dropped for the first that applies. The first four look at the box
#: alone; "duplicate_id" and "over_max_detections" look at the frame's other boxes that passed them.
DROP_REASONS = ("non_finite", "non_positive_size", "outside_image", "too_small", "duplicate_id",
                "over_max_detections")
_SINGLE_BOX_HINT = {
    "non_finite": "has NaN or infinite values",
    "non_positive_size": "has zero or negative size (need x_max > x_min and y_max > y_min)",
    "outside_image": "lies fully outside the image",
}


def image_bounds(image_shape) -> np.ndarray:
    """The box (x_min, y_min, x_max, y_max) covering a whole (H, W, ...) image: (-0.5, -0.5, W-0.5, H-0.5)."""
    height, width = int(image_shape[0]), int(image_shape[1])
    return np.array([-0.5, -0.5, width - 0.5, height - 0.5])


def whole_image_box(image_shape) -> np.ndarray:
    """The box covering a whole (H, W, ...) image, for whole-image mode (same as ``image_bounds``)."""
    return image_bounds(image_shape)


def clip_to_image(box, image_shape) -> np.ndarray:
    """The part of a box (4,) inside the (H, W, ...) image, as float64 (x_min, y_min, x_max, y_max)."""
    b = np.asarray(box, dtype=np.float64).reshape(4)
    bounds = image_bounds(image_shape)
    return np.array([max(b[0], bounds[0]), max(b[1], bounds[1]), min(b[2], bounds[2]), min(b[3], bounds[3])])


def box_problem(box, score: float = 1.0, image_shape=None, min_size: float = 0.0) -> str | None:
    """The first rule a box (4,) in image px breaks, or None: "non_finite" (NaN/inf corner or score),
    "non_positive_size", "outside_image" (no overlap with the image; only with ``image_shape``) or
    "too_small" (the longer side of its part inside the image is below ``min_size`` px)."""
    b = np.asarray(box, dtype=np.float64).reshape(4)
    if not (np.isfinite(b).all() and math.isfinite(score)):
        return "non_finite"
    if b[2] <= b[0] or b[3] <= b[1]:
        return "non_positive_size"
    if image_shape is None:
        return None
    bounds = image_bounds(image_shape)
    if b[2] <= bounds[0] or b[3] <= bounds[1] or b[0] >= bounds[2] or b[1] >= bounds[3]:
        return "outside_image"
    inside = clip_to_image(b, image_shape)
    if max(inside[2] - inside[0], inside[3] - inside[1]) < min_size:
        return "too_small"
    return None


def validate_box(box, image_shape=None) -> np.ndarray:
    """Check one box (x_min, y_min, x_max, y_max) in image px; returns it as float64 or raises ValueError
    naming the box and the rule it breaks (``box_problem`` without a size limit)."""
    b = np.asarray(box, dtype=np.float64).reshape(-1)
    if b.shape[0] != 4:
        raise ValueError(f"box must have 4 values (x_min, y_min, x_max, y_max), got {b.shape[0]}")
    problem = box_problem(b, 1.0, image_shape)
    if problem is not None:
        where = "" if image_shape is None else f" of the {int(image_shape[1])}x{int(image_shape[0])} image"
        raise ValueError(f"box {b.tolist()} {_SINGLE_BOX_HINT[problem]}{where if problem == 'outside_image' else ''}")
    return b


@dataclass(frozen=True)
class Boxes:
    """N detection boxes. xyxy (N, 4) float64 image px; scores (N,) float64; class_ids tuple of N str; ids
    tuple of N str, the detections' own ids (default: "" for every box, i.e. no id).

    The arrays are stored read-only copies, so a ``Boxes`` cannot change after it is built.
    """

    xyxy: np.ndarray
    scores: np.ndarray
    class_ids: tuple
    ids: tuple = ()

    def __post_init__(self):
        xyxy = np.array(self.xyxy, dtype=np.float64)
        xyxy = xyxy.reshape(-1, 4) if xyxy.size else np.zeros((0, 4))
        scores = np.array(self.scores, dtype=np.float64).reshape(-1)
        class_ids = tuple(str(c) for c in self.class_ids)
        ids = tuple(str(i) for i in self.ids) if len(self.ids) else ("",) * xyxy.shape[0]
        if not (xyxy.shape[0] == scores.shape[0] == len(class_ids) == len(ids)):
            raise ValueError(f"Boxes needs as many scores ({scores.shape[0]}), class_ids ({len(class_ids)}) "
                             f"and ids ({len(ids)}, or none) as boxes ({xyxy.shape[0]})")
        xyxy.flags.writeable = False
        scores.flags.writeable = False
        object.__setattr__(self, "xyxy", xyxy)
        object.__setattr__(self, "scores", scores)
        object.__setattr__(self, "class_ids", class_ids)
        object.__setattr__(self, "ids", ids)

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
        return Boxes(self.xyxy[idx], self.scores[idx], tuple(self.class_ids[i] for i in idx),
                     tuple(self.ids[i] for i in idx))


def _check_limits(image_shape, min_size, max_detections) -> None:
    if len(image_shape) < 2 or int(image_shape[0]) <= 0 or int(image_shape[1]) <= 0:
        raise ValueError(f"image_shape must be (H, W, ...) with H, W > 0, got {tuple(image_shape)}")
    if not (math.isfinite(min_size) and min_size >= 0):
        raise ValueError(f"min_size must be a finite number of pixels >= 0, got {min_size}")
    if max_detections is not None and int(max_detections) < 1:
        raise ValueError(f"max_detections must be >= 1 or None (no limit), got {max_detections}")


def box_drop_reasons(boxes: Boxes, image_shape, min_size: float = 0.0, max_detections: int | None = None
                     ) -> tuple[str | None, ...]:
    """Per box, the reason ``validate_boxes`` drops it (one of DROP_REASONS) or None when it is kept."""
    _check_limits(image_shape, float(min_size), max_detections)
    reasons = [box_problem(box, score, image_shape, float(min_size))
               for box, score in zip(boxes.xyxy, boxes.scores)]
    seen_ids = set()
    for i, reason in enumerate(reasons):
        # the first box that passes the per-box rules owns its id; later ones repeat it
        detection_id = boxes.ids[i]
        if reason is None and detection_id:
            if detection_id in seen_ids:
                reasons[i] = "duplicate_id"
            seen_ids.add(detection_id)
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

    A box is dropped for the first rule of ``box_problem`` it breaks, as "duplicate_id" (a non-empty id
    already held by an earlier box that passed those rules: the first usable box with an id keeps it), or as
    "over_max_detections" (beyond the ``max_detections`` highest-scoring boxes left; ties keep the earlier
    box). Kept boxes stay in input order. ``dropped`` maps every reason of DROP_REASONS to its count.
    """
    reasons = box_drop_reasons(boxes, image_shape, min_size, max_detections)
    dropped = {reason: 0 for reason in DROP_REASONS}
    for reason in reasons:
        if reason is not None:
            dropped[reason] += 1
    kept = np.array([i for i, reason in enumerate(reasons) if reason is None], dtype=np.int64)
    return boxes.subset(kept), kept, dropped
