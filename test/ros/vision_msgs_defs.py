"""rosbags-side message builders for tests and bag tools: vision_msgs (registered from the .msg definitions
in ``starmap_ros.ros.vision_msgs_types``), headers, and a CDR round trip so tests see what a bag reader sees.

vision_msgs has no wheel, so these Detection2DArray messages are rosbags dataclasses, serialised to CDR and
deserialised again; they have the same attributes as rclpy's vision_msgs messages. ``rclpy_vision_msgs`` gives
the rclpy package that ``make vision-msgs`` builds (``make test`` sets STARMAP_REQUIRE_VISION_MSGS=1, so there a
missing build fails the test instead of skipping it).
"""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest

from starmap_ros.ros.vision_msgs_types import DETECTION2D_ARRAY, vision_msgs_typestore

__all__ = ["cdr_round_trip", "make_detection2d_array", "make_header", "rclpy_vision_msgs", "typestore"]


def rclpy_vision_msgs():
    """The rclpy ``vision_msgs.msg`` module; skips the test where it is not built, fails under make test."""
    try:
        import vision_msgs.msg as msg
    except ImportError:
        if os.environ.get("STARMAP_REQUIRE_VISION_MSGS") == "1":
            pytest.fail("vision_msgs is not importable although make test built it (make vision-msgs)")
        pytest.skip("vision_msgs not built (run make vision-msgs)")
    return msg


@functools.lru_cache(maxsize=1)
def typestore():
    """One shared ROS 2 Jazzy typestore with vision_msgs registered."""
    return vision_msgs_typestore()


def make_header(stamp_ns: int = 0, frame_id: str = "camera_optical_frame"):
    """A rosbags std_msgs/Header with the stamp given in nanoseconds."""
    types = typestore().types
    stamp = types["builtin_interfaces/msg/Time"](sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    return types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def _hypothesis(class_id: str, score: float):
    types = typestore().types
    pose_type = types["geometry_msgs/msg/PoseWithCovariance"]
    pose = pose_type(
        pose=types["geometry_msgs/msg/Pose"](
            position=types["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
            orientation=types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)),
        covariance=np.zeros(36, dtype=np.float64))
    return types["vision_msgs/msg/ObjectHypothesisWithPose"](
        hypothesis=types["vision_msgs/msg/ObjectHypothesis"](class_id=class_id, score=float(score)), pose=pose)


def make_detection2d_array(boxes_xyxy, scores=None, class_ids=None, thetas=None, header=None, results=None):
    """A rosbags vision_msgs/msg/Detection2DArray with one detection per (x_min, y_min, x_max, y_max) box.

    ``results`` (optional) gives per detection a list of (class_id, score) hypotheses and overrides
    ``scores`` / ``class_ids``; an empty list makes a detection without hypotheses.
    """
    types = typestore().types
    header = header if header is not None else make_header()
    boxes = np.asarray(boxes_xyxy, dtype=np.float64).reshape(-1, 4)
    n = boxes.shape[0]
    scores = np.ones(n) if scores is None else np.asarray(scores, dtype=np.float64)
    class_ids = [str(i) for i in range(n)] if class_ids is None else list(class_ids)
    thetas = np.zeros(n) if thetas is None else np.asarray(thetas, dtype=np.float64)
    detections = []
    for i, (x0, y0, x1, y1) in enumerate(boxes):
        center = types["vision_msgs/msg/Pose2D"](
            position=types["vision_msgs/msg/Point2D"](x=(x0 + x1) / 2.0, y=(y0 + y1) / 2.0), theta=thetas[i])
        bbox = types["vision_msgs/msg/BoundingBox2D"](center=center, size_x=x1 - x0, size_y=y1 - y0)
        hypotheses = results[i] if results is not None else [(class_ids[i], scores[i])]
        detections.append(types["vision_msgs/msg/Detection2D"](
            header=header, results=[_hypothesis(c, s) for c, s in hypotheses], bbox=bbox, id=str(i)))
    return types[DETECTION2D_ARRAY](header=header, detections=detections)


def cdr_round_trip(msg, typename: str):
    """Serialise ``msg`` to CDR and back, as a bag writer and reader would."""
    store = typestore()
    return store.deserialize_cdr(store.serialize_cdr(msg, typename), typename)
