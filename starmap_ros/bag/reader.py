"""Reading rosbag2 bags for the bag tools: ``BagReader`` over a bag directory or a ``.mcap`` / ``.db3`` file.

The parts: ``storage`` finds and opens the storage files (metadata.yaml cross-checked, the rosbags QoS
pitfall avoided, compressed bags through the directory reader), ``typestore`` builds the types that
deserialise the messages (Jazzy + vision_msgs + the bag's own definitions), ``topics`` lists the topics and
picks the tools' inputs. This module iterates the messages: in bag (log-time) order across storage files,
deserialised one by one (a message that cannot be is yielded with its error, not raised), and as a last
guard raises when topics that report messages yield none. Timestamps are integer nanoseconds:
``log_time_ns`` is the bag's receive time; header stamps are read by the callers.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from pathlib import Path

from starmap_ros.bag.storage import STORAGE_SUFFIXES, BagError, guarded, open_storage
from starmap_ros.bag.topics import (
    TopicInfo,
    TopicSelection,
    collect_topics,
)
from starmap_ros.bag.typestore import build_typestore

# the names the bag tools (and tests) have always imported from here
__all__ = ["BagMessage", "BagReader", "open_bag"]


@dataclass(frozen=True)
class BagMessage:
    """One message in bag order. ``msg`` is the rosbags message object, or None when it could not be
    deserialised (``error`` then says why); ``log_time_ns`` is the bag's receive time in nanoseconds."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: object
    error: str | None = None


class BagReader(TopicSelection):
    """An open bag: topics, notes about what was found, and messages in bag (log-time) order.

    path: a rosbag2 bag directory (with or without metadata.yaml) or a single .mcap / .db3 file.
    Raises BagError for a missing path, an unrecognised file, or a bag that cannot be opened.
    Use as a context manager or call ``close``.
    """

    def __init__(self, path):
        self.path = Path(path)
        self._storage = open_storage(self.path)
        self.storage_files = self._storage.storage_files
        self.notes: list[str] = self._storage.notes
        self.qos_mismatch = self._storage.qos_mismatch
        connections = [c for r in self._storage.readers for c in r.connections]
        self.typestore, self.unknown_types = build_typestore(connections)
        self.topics: dict[str, TopicInfo] = collect_topics(connections, self.notes)

    @property
    def storage_ids(self) -> list[str]:
        """Storage plugin of each storage file ("mcap" or "sqlite3")."""
        return [STORAGE_SUFFIXES.get(Path(p).suffix, "?") for p in self.storage_files]

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def _deserialize(self, topic: str, msgtype: str, timestamp: int, raw) -> BagMessage:
        try:
            return BagMessage(topic, msgtype, int(timestamp), self.typestore.deserialize_cdr(raw, msgtype))
        except Exception as error:  # rosbags raises assorted errors for short or malformed CDR data
            return BagMessage(topic, msgtype, int(timestamp), None,
                              f"{type(error).__name__}: {error}".strip())

    def raw_messages(self, topics):
        """(topic, msgtype, log_time_ns, raw CDR bytes) of ``topics`` in log-time order, across files."""
        wanted = set(topics)
        for topic in wanted:
            if topic not in self.topics:
                raise BagError(f"no topic {topic} in bag {self.path}; its topics are:\n"
                               + self.describe_topics())
        generators = []
        for reader, path in zip(self._storage.readers, self._storage.reader_paths):
            connections = [c for c in reader.connections if c.topic in wanted]
            if connections:
                generators.append(guarded(reader.messages(connections=connections), path))
        reported = sum(self.topics[t].count for t in wanted)
        yielded = 0
        for connection, timestamp, raw in heapq.merge(*generators, key=lambda item: item[1]):
            yielded += 1
            yield connection.topic, connection.msgtype, timestamp, raw
        if yielded == 0 and reported > 0:
            raise BagError(f"bag {self.path} reports {reported} messages on {', '.join(sorted(wanted))} but "
                           "yielded none (metadata.yaml QoS differs from the storage file?): pass the "
                           "storage file (.mcap / .db3) itself instead of the directory")

    def messages(self, topics):
        """``BagMessage``s of ``topics`` in log-time order (unknown types raise BagError first)."""
        for topic in topics:
            if topic in self.topics:
                self.require_known_type(topic)
        for topic, msgtype, timestamp, raw in self.raw_messages(topics):
            yield self._deserialize(topic, msgtype, timestamp, raw)

    def first_message(self, topic: str) -> BagMessage | None:
        """The first message on ``topic``, or None when it has none."""
        generator = self.messages([topic])
        try:
            return next(generator, None)
        except BagError:
            return None
        finally:
            generator.close()

    def close(self) -> None:
        self._storage.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_bag(path) -> BagReader:
    """Open a bag directory or storage file (see ``BagReader``)."""
    return BagReader(path)
