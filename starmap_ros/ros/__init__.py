"""The ROS shell: the rclpy node, its parameters, message conversions and diagnostics.

Only ``node`` (and the lifecycle variant) imports rclpy at module level; the message conversions work on
rclpy and rosbags messages alike, so the bag tools share them.
"""
