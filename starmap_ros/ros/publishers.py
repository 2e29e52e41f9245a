"""The node's result topics: one frame's results published as detections, keypoints, poses, markers, TF, debug image.

All are built from one refined ``FrameResult`` (``runtime.refine``: with ``temporal_filter: so3`` the filtered
orientation, an estimate hidden by ``min_confidence`` "no estimate" in each), so they always agree, and all
carry the image's header (so stamps and frame ids line up with the input), on OUTPUT_QOS:
- ``~/detections`` vision_msgs/Detection3DArray, the primary output, when vision_msgs is importable
  (``detection3d_messages``: score = each object's orientation confidence, rotation covariance block from
  the refiner); without it the node runs and says so once;
- ``~/keypoints`` (with x, y, z on each keypoint's ray, so RViz shows it), ``~/pose`` and ``~/poses`` for simple
  consumers; ``~/markers`` and ``~/debug_image`` are built only when someone subscribes or a parameter asks
  for them (they cost more than the rest together);
- with ``publish_tf``, one TF frame per object on ``/tf`` (``tf_messages``).
Message contents and the position convention: ``result_messages``.
"""

from __future__ import annotations

from starmap_ros.ros.qos import message_class, output_publisher
from starmap_ros.ros.result_messages import (
    debug_image_message,
    keypoints_message,
    marker_array_message,
    pose_array_message,
    pose_stamped_messages,
)

RESULT_TOPICS = {"keypoints": "PointCloud2", "pose": "PoseStamped", "poses": "PoseArray",
                 "markers": "MarkerArray", "debug_image": "Image"}  # private names: ~/<topic>
NO_VISION_MSGS = ("vision_msgs is not installed: ~/detections (vision_msgs/Detection3DArray, the primary output) "
                  "is not published; install ros-jazzy-vision-msgs (or `make vision-msgs` for pip installs)")


def detection3d_array_class():
    """vision_msgs/Detection3DArray, or None when vision_msgs is not importable."""
    try:
        from vision_msgs.msg import Detection3DArray
    except ImportError:
        return None
    return Detection3DArray


class ResultPublishers:
    """The publishers of ``RESULT_TOPICS`` (plus ``~/detections`` and ``/tf`` where available and asked for)
    on ``node`` (rclpy Node). publish_tf: create the /tf publisher (tf2_msgs must be importable: ImportError
    with the fix otherwise)."""

    def __init__(self, node, publish_tf: bool = False):
        self._node = node
        self._publishers = {name: output_publisher(node, message_class(kind), f"~/{name}")
                            for name, kind in RESULT_TOPICS.items()}
        detections = detection3d_array_class()
        if detections is not None:
            self._publishers["detections"] = output_publisher(node, detections, "~/detections")
        else:
            node.get_logger().warning(NO_VISION_MSGS)
        self._tf_message = None
        if publish_tf:
            from starmap_ros.ros.tf_messages import TF_TOPIC, tf2_message_class

            self._tf_message = tf2_message_class()
            self._publishers["tf"] = output_publisher(node, self._tf_message, TF_TOPIC)

    def destroy(self) -> None:
        """Destroy every publisher (the lifecycle node's deactivate)."""
        for publisher in self._publishers.values():
            self._node.destroy_publisher(publisher)
        self._publishers = {}

    def publish(self, image, header, frame, settings, camera, boxes=None) -> None:
        """Publish one frame. image: the RGB uint8 (H, W, 3) it came from (for the debug image); header: the
        input image's std_msgs/Header; frame: FrameResult; settings: NodeSettings (object sizes, output
        switches, TF prefix); camera: PinholeCamera of the image; boxes: the Boxes given to the pipeline
        (detection ids; None in whole-image mode)."""
        pub = self._publishers
        sizes = settings.object_size_map
        if "detections" in pub:
            from starmap_ros.ros.detection3d_messages import detection3d_array_message

            pub["detections"].publish(detection3d_array_message(frame, boxes, header, camera, sizes))
        pub["keypoints"].publish(keypoints_message(frame, header, camera, sizes))
        for pose in pose_stamped_messages(frame, header, camera, sizes):
            pub["pose"].publish(pose)
        pub["poses"].publish(pose_array_message(frame, header, camera, sizes))
        if settings.publish_markers or pub["markers"].get_subscription_count():
            pub["markers"].publish(marker_array_message(frame, header, camera, sizes))
        if settings.publish_debug_image or pub["debug_image"].get_subscription_count():
            pub["debug_image"].publish(debug_image_message(image, frame, header))
        if self._tf_message is not None:
            from starmap_ros.ros.tf_messages import object_transforms

            transforms = object_transforms(frame, boxes, header, camera, settings.tf_prefix, sizes)
            if transforms:
                pub["tf"].publish(self._tf_message(transforms=transforms))
