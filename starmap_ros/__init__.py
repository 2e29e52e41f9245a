"""starmap_ros: category-agnostic keypoints and viewpoints (StarMap, Zhou et al., ECCV 2018) for ROS 2.

Layers, arrows pointing down only (docs/architecture.md):
- ``ros/`` (the rclpy node, parameters, message conversions) and ``bag/`` (the rosbag tools): the shells;
- ``runtime/``: the model spec, the ONNX Runtime session, the pipeline and the input gate, no ROS;
- ``core/``: numpy + OpenCV maths (geometry, boxes, crops, decoding, viewpoint, keypoint ids, metrics).

``from starmap_ros import StarMap`` is the ROS-free facade (``StarMap()(image_rgb, boxes)``). It is loaded on
first use, so importing a core module pulls in neither onnxruntime nor the pipeline. This package never
imports torch.
"""

__version__ = "0.1.0"
__all__ = ["StarMap", "__version__"]


def __getattr__(name):
    if name == "StarMap":
        from starmap_ros.starmap import StarMap

        return StarMap
    raise AttributeError(f"module 'starmap_ros' has no attribute {name!r}")
