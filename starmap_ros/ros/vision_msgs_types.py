"""The vision_msgs 4.1.1 definitions (Humble, Jazzy) for rosbags typestores, read from the package's .msg files.

vision_msgs has no wheel on the package index, so the package carries its own interface package in
``starmap_ros/interfaces/vision_msgs`` (the 16 messages, written to the 4.1.1 field lists; ``make vision-msgs``
builds it into the venv for rclpy). The same .msg files register the types into a rosbags typestore, so bags and
tests can carry ``vision_msgs/msg/Detection2DArray`` and ``Detection3DArray`` without an installed vision_msgs.
rosbags is imported only when registering, so the runtime node does not need it.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

MSG_DIR = Path(__file__).resolve().parent.parent / "interfaces" / "vision_msgs" / "msg"
DETECTION2D_ARRAY = "vision_msgs/msg/Detection2DArray"
DETECTION3D_ARRAY = "vision_msgs/msg/Detection3DArray"


@lru_cache(maxsize=1)
def vision_msgs_definitions() -> dict[str, str]:
    """{"vision_msgs/msg/Name": .msg text} for every message of the packaged interface package."""
    files = sorted(MSG_DIR.glob("*.msg"))
    if not files:
        raise FileNotFoundError(f"no vision_msgs .msg files in {MSG_DIR}: the package install is incomplete "
                                f"(reinstall starmap_ros)")
    return {f"vision_msgs/msg/{path.stem}": path.read_text() for path in files}


def register_vision_msgs(typestore) -> None:
    """Register the vision_msgs definitions into a rosbags typestore (no-op for ones already there)."""
    from rosbags.typesys import get_types_from_msg

    types = {}
    for name, text in vision_msgs_definitions().items():
        if name not in typestore.types:
            types.update(get_types_from_msg(text, name))
    if types:
        typestore.register(types)


def vision_msgs_typestore():
    """A fresh ROS 2 Jazzy rosbags typestore with the vision_msgs types registered."""
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    register_vision_msgs(typestore)
    return typestore


VISION_MSGS_DEFINITIONS: dict[str, str] = vision_msgs_definitions()
