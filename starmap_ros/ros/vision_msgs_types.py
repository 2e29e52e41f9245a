"""The ROS 2 Jazzy vision_msgs definitions this package reads, for registering into a rosbags typestore.

vision_msgs is not always installed (and never installable from the package index), but bags and tests
still carry ``vision_msgs/msg/Detection2DArray``. rosbags can (de)serialise it once the .msg definitions
below are registered. They follow vision_msgs 4.x (Humble, Jazzy): Detection2D has header, results, bbox
and id; BoundingBox2D's centre is a vision_msgs/Pose2D made of a Point2D position and a theta (radians).
rosbags is imported only when registering, so the runtime node does not need it.
"""

from __future__ import annotations

VISION_MSGS_DEFINITIONS: dict[str, str] = {
    "vision_msgs/msg/Point2D": """\
# A point in image pixels (sub-pixel precision).
float64 x
float64 y
""",
    "vision_msgs/msg/Pose2D": """\
# A position in image pixels and an in-plane orientation in radians.
vision_msgs/Point2D position
float64 theta
""",
    "vision_msgs/msg/BoundingBox2D": """\
# A box in image pixels, possibly rotated by center.theta about its centre.
vision_msgs/Pose2D center
float64 size_x
float64 size_y
""",
    "vision_msgs/msg/ObjectHypothesis": """\
# A class label and its confidence.
string class_id
float64 score
""",
    "vision_msgs/msg/ObjectHypothesisWithPose": """\
# A class hypothesis with a 6D pose of the object (unused for 2D detections).
vision_msgs/ObjectHypothesis hypothesis
geometry_msgs/PoseWithCovariance pose
""",
    "vision_msgs/msg/Detection2D": """\
# One 2D detection: class hypotheses and a box.
std_msgs/Header header
vision_msgs/ObjectHypothesisWithPose[] results
vision_msgs/BoundingBox2D bbox
string id
""",
    "vision_msgs/msg/Detection2DArray": """\
# All 2D detections of one image.
std_msgs/Header header
vision_msgs/Detection2D[] detections
""",
}

DETECTION2D_ARRAY = "vision_msgs/msg/Detection2DArray"


def register_vision_msgs(typestore) -> None:
    """Register the vision_msgs definitions above into a rosbags typestore (no-op for ones already there)."""
    from rosbags.typesys import get_types_from_msg

    types = {}
    for name, text in VISION_MSGS_DEFINITIONS.items():
        if name not in typestore.types:
            types.update(get_types_from_msg(text, name))
    if types:
        typestore.register(types)


def vision_msgs_typestore():
    """A fresh ROS 2 Jazzy rosbags typestore with the vision_msgs types registered."""
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    register_vision_msgs(typestore)
    return typestore
