"""The ROS shell: the rclpy node, its parameters, message conversions and diagnostics.

Only the node's own modules (``node``, ``node_startup``, ``qos``, ``publishers``) import
rclpy at module level; the message conversions work on rclpy and rosbags messages alike, so the bag tools share
them.
"""
