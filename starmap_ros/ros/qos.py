"""QoS of the node's topics, their subscriptions and publishers, and the incompatible-QoS warning.

Inputs are sensor-data QoS (best effort, volatile: they hear reliable and best-effort publishers alike) and
accept ``qos_overrides./<topic>.subscription.*`` parameters; outputs are reliable + volatile, depth 10. An
incompatible peer means nothing flows at all, so both sides warn (throttled) with the fix.
"""

from __future__ import annotations

from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.qos import QoSProfile, qos_policy_name_from_kind, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions

from starmap_ros.ros.reporting import THROTTLE_S

INPUT_QOS = qos_profile_sensor_data
OUTPUT_QOS = QoSProfile(depth=10)
INCOMPATIBLE_QOS_ADVICE = {
    "subscription": "inputs are best effort + volatile by default (they hear reliable and best-effort "
                    "publishers); the qos_overrides./<topic>.subscription.* parameters change them",
    "publisher": "outputs are reliable + volatile, depth 10: subscribe with volatile durability",
}


def incompatible_qos_warning(logger, kind: str):
    """A QoS event callback for a ``kind`` ("subscription" or "publisher") that warns with the fix."""
    advice = INCOMPATIBLE_QOS_ADVICE[kind]

    def warn(info) -> None:
        policy = qos_policy_name_from_kind(info.last_policy_kind)
        logger.warning(f"a {kind} of this node has {info.total_count} incompatible QoS peer(s) (policy "
                       f"{policy}): nothing flows between them; {advice}", throttle_duration_sec=THROTTLE_S)
    return warn


def subscribe_input(node, msg_type, topic: str, callback, callback_group):
    """An input subscription: sensor-data QoS, overridable by parameters, warning on incompatible peers."""
    events = SubscriptionEventCallbacks(incompatible_qos=incompatible_qos_warning(node.get_logger(),
                                                                                  "subscription"))
    return node.create_subscription(msg_type, topic, callback, INPUT_QOS, callback_group=callback_group,
                                    event_callbacks=events,
                                    qos_overriding_options=QoSOverridingOptions.with_default_policies())


def output_publisher(node, msg_type, topic: str, warn_incompatible: bool = True):
    """An output publisher (OUTPUT_QOS), warning on incompatible subscribers unless told not to."""
    events = PublisherEventCallbacks(incompatible_qos=incompatible_qos_warning(node.get_logger(), "publisher")) \
        if warn_incompatible else None
    return node.create_publisher(msg_type, topic, OUTPUT_QOS, event_callbacks=events)


def message_class(name: str):
    """Message classes by short name (imported on use so that importing the node stays cheap for --help)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, PoseStamped
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
    from visualization_msgs.msg import MarkerArray

    return {"DiagnosticArray": DiagnosticArray, "PoseArray": PoseArray, "PoseStamped": PoseStamped,
            "CameraInfo": CameraInfo, "Image": Image, "CompressedImage": CompressedImage, "PointCloud2": PointCloud2,
            "MarkerArray": MarkerArray}[name]
