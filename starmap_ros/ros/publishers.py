"""The node's result topics: one frame's results published as keypoints, poses, markers and debug image.

All carry the image's header (so stamps and frame ids line up with the input), on OUTPUT_QOS. ``~/markers``
and ``~/debug_image`` are built only when someone subscribes or a parameter asks for them (they cost more
than the rest together). Message contents and the position convention: ``result_messages``.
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


class ResultPublishers:
    """The publishers of ``RESULT_TOPICS`` on ``node`` (rclpy Node)."""

    def __init__(self, node):
        self._publishers = {name: output_publisher(node, message_class(kind), f"~/{name}")
                            for name, kind in RESULT_TOPICS.items()}

    def publish(self, image, header, frame, settings, camera) -> None:
        """Publish one frame. image: the RGB uint8 (H, W, 3) it came from (for the debug image); header: the
        input image's std_msgs/Header; frame: FrameResult; settings: NodeSettings (object sizes, output
        switches); camera: PinholeCamera of the image."""
        pub = self._publishers
        sizes = settings.object_size_map
        pub["keypoints"].publish(keypoints_message(frame, header))
        for pose in pose_stamped_messages(frame, header, camera, sizes):
            pub["pose"].publish(pose)
        pub["poses"].publish(pose_array_message(frame, header, camera, sizes))
        if settings.publish_markers or pub["markers"].get_subscription_count():
            pub["markers"].publish(marker_array_message(frame, header, camera, sizes))
        if settings.publish_debug_image or pub["debug_image"].get_subscription_count():
            pub["debug_image"].publish(debug_image_message(image, frame, header))
