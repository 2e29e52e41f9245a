"""starmap_ros: category-agnostic keypoints and viewpoints (StarMap, Zhou et al., ECCV 2018) for ROS 2.

The pure core (``geometry``, ``crop``, ``decode``, ``viewpoint``, ``keypoint_ids``, ``metrics``, ``model_spec``)
needs only numpy and OpenCV; the ROS shells (node, message conversions, bag tools) import rclpy lazily.
This package never imports torch.
"""

__version__ = "0.1.0"
