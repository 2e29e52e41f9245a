"""The topics of a bag and how the tools pick theirs: by flag, else the one topic of the right type.

``TopicSelection`` is the query side of ``BagReader`` (it needs ``path``, ``topics``: {name: TopicInfo} and
``unknown_types``: {msgtype: reason}). Detections are a vision_msgs Detection2DArray or a PointCloud2 box
table (``BOX_TABLE_FIELDS``, told apart from other clouds by its first message's fields).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from starmap_ros.bag.storage import BagError
from starmap_ros.ros.detection_messages import BOX_TABLE_FIELDS

if TYPE_CHECKING:  # the reader mixes TopicSelection in; imported for annotations only
    from starmap_ros.bag.reader import BagReader

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
DETECTION_ARRAY_TYPE = "vision_msgs/msg/Detection2DArray"
POINTCLOUD_TYPE = "sensor_msgs/msg/PointCloud2"


@dataclass(frozen=True)
class TopicInfo:
    """A topic of the bag: its name, its one message type and its message count in the storage files."""

    name: str
    msgtype: str
    count: int


def collect_topics(connections, notes: list[str]) -> dict[str, TopicInfo]:
    """One TopicInfo per topic name; a topic with several types is left out and noted."""
    types: dict[str, set] = {}
    counts: dict[str, int] = {}
    for c in connections:
        types.setdefault(c.topic, set()).add(c.msgtype)
        counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
    topics = {}
    for name in sorted(types):
        if len(types[name]) > 1:
            notes.append(f"topic {name} carries several types {sorted(types[name])}: ignored")
            continue
        topics[name] = TopicInfo(name, next(iter(types[name])), counts[name])
    return topics


class TopicSelection:
    """Topic queries of an open bag (mixed into ``BagReader``)."""

    path: object
    topics: dict
    unknown_types: dict

    def describe_topics(self, topics=None) -> str:
        """One indented line per topic: name (type, count)."""
        names = sorted(self.topics) if topics is None else list(topics)
        if not names:
            return "  (none)"
        return "\n".join(f"  {n} ({self.topics[n].msgtype}, {self.topics[n].count} msgs)" for n in names)

    def require_known_type(self, topic: str) -> None:
        """Raise BagError when ``topic``'s type cannot be deserialised."""
        msgtype = self.topics[topic].msgtype
        if msgtype in self.unknown_types:
            raise BagError(f"cannot read topic {topic} of bag {self.path}: {self.unknown_types[msgtype]}")

    def select_topic(self, given: str | None, types, what: str, flag: str, candidates=None) -> str:
        """The topic to read for ``what``: ``given`` (checked), else the one topic whose type is in ``types``
        (or of ``candidates`` when given). Raises BagError listing the topics when none or several fit."""
        types = tuple(types)
        if given:
            if given not in self.topics:
                raise BagError(f"{flag} {given}: no such topic in {self.path}; its topics are:\n"
                               + self.describe_topics())
            if self.topics[given].msgtype not in types:
                raise BagError(f"{flag} {given} has type {self.topics[given].msgtype}; {what} must be one of "
                               f"{', '.join(types)}")
            self.require_known_type(given)
            return given
        if candidates is None:
            candidates = [n for n, t in self.topics.items() if t.msgtype in types]
        if not candidates:
            raise BagError(f"bag {self.path} has no {what} topic (type {' or '.join(types)}); its topics "
                           "are:\n" + self.describe_topics())
        if len(candidates) > 1:
            raise BagError(f"bag {self.path} has several {what} topics; choose one with {flag}:\n"
                           + self.describe_topics(candidates))
        self.require_known_type(candidates[0])
        return candidates[0]


def pointcloud_fields(reader: BagReader, topic: str) -> set[str]:
    """Field names of the first PointCloud2 on ``topic`` (empty when it has no readable message)."""
    first = reader.first_message(topic)
    if first is None or first.msg is None:
        return set()
    return {str(field.name) for field in first.msg.fields}


def detection_candidates(reader: BagReader) -> list[str]:
    """Topics that can be the detections input: Detection2DArray, or a PointCloud2 with box-table fields."""
    candidates = []
    for name, info in reader.topics.items():
        if info.msgtype == DETECTION_ARRAY_TYPE:
            candidates.append(name)
        elif info.msgtype == POINTCLOUD_TYPE and info.count > 0 \
                and set(BOX_TABLE_FIELDS) <= pointcloud_fields(reader, name):
            candidates.append(name)
    return candidates


def select_detections_topic(reader: BagReader, given: str | None, required: bool = True) -> str | None:
    """The detections topic: ``given`` (checked) or the one candidate. Without candidates: BagError when
    ``required`` (the text says how to run in whole-image mode), else None."""
    types = (DETECTION_ARRAY_TYPE, POINTCLOUD_TYPE)
    if given:
        topic = reader.select_topic(given, types, "detections", "--detections-topic")
        if reader.topics[topic].msgtype == POINTCLOUD_TYPE \
                and not set(BOX_TABLE_FIELDS) <= pointcloud_fields(reader, topic):
            raise BagError(f"--detections-topic {topic} is a PointCloud2 without the box-table fields "
                           f"{list(BOX_TABLE_FIELDS)}: name a Detection2DArray or box-table topic")
        return topic
    candidates = detection_candidates(reader)
    if not candidates and not required:
        return None
    if not candidates:
        raise BagError(f"bag {reader.path} has no detections topic (vision_msgs/msg/Detection2DArray, or a "
                       f"PointCloud2 box table with {list(BOX_TABLE_FIELDS)}); pass --detections-topic none "
                       "to treat each whole image as one object. Its topics are:\n"
                       + reader.describe_topics())
    return reader.select_topic(None, types, "detections", "--detections-topic", candidates=candidates)
