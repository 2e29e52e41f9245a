"""The packaged vision_msgs interfaces (``make vision-msgs``) are wire-compatible with upstream vision_msgs 4.1.1.

Jazzy checks RIHS01 type hashes on the wire; the hashes below are upstream's (a real Jazzy vision_msgs build),
so a node using our build interoperates with detectors built against the real package. ``make test`` sets
STARMAP_REQUIRE_VISION_MSGS=1, so there a missing build fails instead of skipping.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from starmap_ros.ros.vision_msgs_types import MSG_DIR, vision_msgs_definitions
from test.ros.vision_msgs_defs import rclpy_vision_msgs

DOMAIN_ID = 97  # unique among the tests (grep DOMAIN_ID)
UPSTREAM_HASHES = {
    "Detection2DArray": "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968",
}
MESSAGES_4_1_1 = {"Point2D", "Pose2D", "BoundingBox2D", "BoundingBox2DArray", "BoundingBox3D", "BoundingBox3DArray",
                  "ObjectHypothesis", "ObjectHypothesisWithPose", "Classification", "Detection2D",
                  "Detection2DArray", "Detection3D", "Detection3DArray", "VisionClass", "LabelInfo", "VisionInfo"}


def test_packaged_definitions_are_the_4_1_1_message_set():
    assert {name.rsplit("/", 1)[1] for name in vision_msgs_definitions()} == MESSAGES_4_1_1
    fields = [line for line in (MSG_DIR / "Detection2D.msg").read_text().splitlines()
              if line and not line.startswith("#")]
    assert fields == ["std_msgs/Header header", "vision_msgs/ObjectHypothesisWithPose[] results",
                      "vision_msgs/BoundingBox2D bbox", "string id"]


def _installed_hash(module, name: str) -> str:
    """The RIHS01 hash rosidl generated for ``name`` (share/vision_msgs/msg/NAME.json of the install)."""
    package_dir = Path(module.__file__).resolve().parents[1]
    for prefix in [*package_dir.parents]:
        description = prefix / "share" / "vision_msgs" / "msg" / f"{name}.json"
        if description.is_file():
            hashes = json.loads(description.read_text())["type_hashes"]
            return next(h["hash_string"] for h in hashes if h["type_name"] == f"vision_msgs/msg/{name}")
    raise AssertionError(f"no share/vision_msgs/msg/{name}.json above {package_dir}")


def test_built_type_hash_equals_upstream():
    msg = rclpy_vision_msgs()
    for name, expected in UPSTREAM_HASHES.items():
        assert _installed_hash(msg, name) == expected


def test_rclpy_advertises_the_upstream_hash(monkeypatch):
    """The hash rclpy puts on the wire for a Detection2DArray publisher (graph API, one process, own domain)."""
    msg = rclpy_vision_msgs()
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    try:
        node = rclpy.create_node("hash_probe", context=context)
        node.create_publisher(msg.Detection2DArray, "probe_detections", 1)
        deadline = time.monotonic() + 10
        infos = []
        while not infos and time.monotonic() < deadline:
            infos = node.get_publishers_info_by_topic("/probe_detections")
            time.sleep(0.05)
        assert infos, "own publisher not visible in the graph"
        assert str(infos[0].topic_type_hash) == UPSTREAM_HASHES["Detection2DArray"]
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
