"""One TF frame per object (``publish_tf``): geometry_msgs/TransformStamped children of the image's frame.

Frame names: ``<tf_prefix><category>_<id>``, the id being the input detection's id (``Boxes.ids``,
Detection2D.id) or, where the input has none (box table, whole image, empty id), its index in the frame's
detections. Characters other than letters, digits and ``_`` become ``_`` (TF frame ids are path-like names).
Only objects with an orientation estimate get a frame. The transform is the object's pose in the image's
optical frame (``header.frame_id``): translation ``result_messages.object_position`` (metres with
camera_info and ``object_sizes``, else on the ray at unit depth), rotation ``ObjectResult.quaternion``.

The frames go out as tf2_msgs/TFMessage on ``/tf`` (what tf2 listeners read); tf2_ros itself is not needed.
"""

from __future__ import annotations

import re

import numpy as np

from starmap_ros.ros.result_messages import object_position

TF_TOPIC = "/tf"
_UNSAFE = re.compile(r"[^A-Za-z0-9_]")


def object_frame_id(prefix: str, category: str, detection_id: str, index: int) -> str:
    """``<prefix><category>_<id or index>`` with unsafe characters replaced (see the module docstring)."""
    name = f"{category or 'object'}_{detection_id if detection_id else index}"
    return str(prefix) + _UNSAFE.sub("_", name)


def tf2_message_class():
    """tf2_msgs/TFMessage; ImportError with the fix when the package is missing."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError as error:
        raise ImportError("publish_tf needs the tf2_msgs message package (ros-jazzy-tf2-msgs, part of any "
                          "ROS 2 install; not in the pip wheels): install it, or set publish_tf false") from error
    return TFMessage


def object_transforms(frame, boxes, header, camera, prefix: str = "", sizes: dict | None = None) -> list:
    """geometry_msgs/TransformStamped per object with an estimate (rclpy messages), child frames named by
    ``object_frame_id``. frame: FrameResult; boxes: the Boxes given to the pipeline (None = no ids);
    header: the image's; camera: PinholeCamera; sizes: category -> metres (``object_sizes``)."""
    from geometry_msgs.msg import Quaternion, Transform, TransformStamped, Vector3

    ids = boxes.ids if boxes is not None else None
    transforms = []
    for obj in frame.objects:
        if not obj.has_estimate:
            continue
        position = object_position(obj, camera, (sizes or {}).get(obj.category))
        if not np.all(np.isfinite(position)):
            continue
        detection_id = ids[obj.detection_index] if ids is not None else ""
        x, y, z, w = (float(q) for q in obj.quaternion)
        transforms.append(TransformStamped(
            header=header,
            child_frame_id=object_frame_id(prefix, obj.category, detection_id, obj.detection_index),
            transform=Transform(translation=Vector3(x=float(position[0]), y=float(position[1]),
                                                    z=float(position[2])),
                                rotation=Quaternion(x=x, y=y, z=z, w=w))))
    return transforms
