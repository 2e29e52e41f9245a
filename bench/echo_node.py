"""A node that does nothing: the floor under the node-overhead figure (``python -m bench.echo_node``).

It subscribes ``image`` and ``detections`` as ``starmap_node`` does (sensor-data QoS, a SingleThreadedExecutor)
and answers every image at once with an empty ``~/poses`` PoseArray carrying the image's header, under the
node name ``starmap_node``, so the node-overhead client times it exactly like the real node: what remains is
rclpy and DDS moving a 640x480 image in and a message out.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    import rclpy
    from geometry_msgs.msg import PoseArray
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.qos import QoSProfile, qos_profile_sensor_data
    from sensor_msgs.msg import Image, PointCloud2

    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(prog="python -m bench.echo_node", description=__doc__.split("\n\n")[0])
    parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    node = rclpy.create_node("starmap_node")
    publisher = node.create_publisher(PoseArray, "~/poses", QoSProfile(depth=10))
    node.create_subscription(Image, "image", lambda msg: publisher.publish(PoseArray(header=msg.header)),
                             qos_profile_sensor_data)
    node.create_subscription(PointCloud2, "detections", lambda msg: None, qos_profile_sensor_data)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
