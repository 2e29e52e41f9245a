"""Hand-built pipeline results (ObjectResult / FrameResult) for the message builders' tests: every value is
chosen so that the expected message fields can be computed by hand."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from starmap_ros.runtime.results import FrameResult, FrameTiming, ObjectResult

IMAGE_SHAPE = (100, 140)  # H, W: the assumed camera has f = 140 px and its principal point at (69.5, 49.5)
QUARTER_TURN_Z = (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))  # x, y, z, w: 90 degrees about the optical z


def make_object(index: int, box, keypoints_xy=(), scores=(), estimate: bool = True, status: str = "ok",
                class_id: str = "chair", category: str | None = None, scale: float | None = None,
                side: float | None = None) -> ObjectResult:
    """One ObjectResult; ``estimate`` gives it the quarter turn about z; ``side`` a crop of that side (px)."""
    xy = np.asarray(keypoints_xy, dtype=np.float64).reshape(-1, 2)
    k = xy.shape[0]
    rotation = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) if estimate else None
    return ObjectResult(
        detection_index=index, box=np.asarray(box, dtype=np.float64), class_id=class_id,
        category=category if category is not None else class_id, detection_score=1.0, status=status,
        keypoints_xy=xy, keypoint_scores=np.asarray(scores, dtype=np.float64).reshape(k),
        keypoint_ids=np.arange(k, dtype=np.int64), canview=np.zeros((k, 3)), depth=np.zeros(k),
        rotation_view=rotation, rotation_optical=rotation,
        quaternion=np.array(QUARTER_TURN_Z) if estimate else None, scale=scale if estimate else None,
        transform=SimpleNamespace(side=side) if side is not None else None)


def make_frame(objects) -> FrameResult:
    return FrameResult(list(objects), {}, FrameTiming(), IMAGE_SHAPE)
