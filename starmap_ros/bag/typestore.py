"""The typestore that deserialises a bag's messages: ROS 2 Jazzy, vision_msgs, and the bag's own definitions.

vision_msgs is not a standard Jazzy type in rosbags; ``starmap_ros.ros.vision_msgs_types`` supplies its .msg
definitions, and where the bag embeds its own (mcap schemas, rosbag2 message_definition) those win. Types that
stay unknown are returned with the reason, so that a tool can say which topic it cannot read and why.
"""

from __future__ import annotations

from starmap_ros.ros.vision_msgs_types import VISION_MSGS_DEFINITIONS


def _unknown_type_reason(connection) -> str:
    return (f"type {connection.msgtype} is not a ROS 2 Jazzy standard type, not vision_msgs, and the bag "
            "carries no definition of it")


def _definitions_of(connection) -> dict:
    """rosbags parse trees of the types a connection's embedded definition describes (may be empty)."""
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    msgdef = connection.msgdef
    if msgdef.format == MessageDefinitionFormat.MSG and msgdef.data.strip():
        return get_types_from_msg(msgdef.data, connection.msgtype)
    if msgdef.format == MessageDefinitionFormat.IDL and msgdef.data.strip():
        separator = "=" * 80 + "\n"
        types = {}
        parts = msgdef.data.split(separator)[1:] if msgdef.data.startswith(separator) else [msgdef.data]
        for part in parts:
            idl = part.split("\n", 1)[1] if part.startswith("IDL: ") else part
            types.update(get_types_from_idl(idl))
        return types
    return {}


def build_typestore(connections) -> tuple[object, dict[str, str]]:
    """A Jazzy typestore with vision_msgs and the bag's embedded definitions; returns (typestore,
    {msgtype: reason} of the types that remain unknown)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    bag_types: dict = {}
    for connection in connections:
        if connection.msgtype in typestore.types:
            continue
        try:
            bag_types.update(_definitions_of(connection))
        except Exception:  # an unparsable embedded definition leaves the type unknown, reported below
            continue
    own_vision = {}
    for name, text in VISION_MSGS_DEFINITIONS.items():
        own_vision.update(get_types_from_msg(text, name))
    for name, tree in own_vision.items():
        bag_types.setdefault(name, tree)
    for name, tree in bag_types.items():
        if name in typestore.types:
            continue
        try:
            typestore.register({name: tree})
        except Exception:  # a bag definition that conflicts with a known one: keep the known one
            continue
    unknown = {c.msgtype: _unknown_type_reason(c) for c in connections if c.msgtype not in typestore.types}
    return typestore, unknown
