"""Developer tools that drive the real node: the soak harness and its DDS helpers
(``python -m starmap_ros.tools.soak``). They import rclpy; the tiny generated model needs the ``onnx``
package (dev extras)."""
