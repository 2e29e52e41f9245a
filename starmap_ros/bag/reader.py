"""Reading rosbag2 bags for the bag tools: a bag directory or a single ``.mcap`` / ``.db3`` storage file.

Bags are often copied without their metadata.yaml, or written by tools other than rosbag2, so the storage
files are what gets read: a directory's metadata.yaml is parsed and cross-checked, then its storage files are
opened directly. That also avoids a rosbags 0.11.9 pitfall: a bag *directory* whose metadata.yaml QoS strings
differ from the storage file's reports messages but yields none (rosbags matches connections by QoS). The
mismatch is detected and reported in ``BagReader.notes``; a compressed bag, which must go through the
directory reader, raises ``BagError`` saying what to do instead. As a last guard, ``messages`` raises when a
topic that reports messages yields none.

Messages are deserialised with a ROS 2 Jazzy typestore plus the vision_msgs definitions of
``starmap_ros.ros.vision_msgs_types`` (the bag's own definitions win where it carries them) plus whatever other
definitions the bag embeds. Timestamps are integer nanoseconds: ``log_time_ns`` is the bag's receive time;
header stamps are read by the callers.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from pathlib import Path

from starmap_ros.ros.detection_messages import BOX_TABLE_FIELDS
from starmap_ros.ros.vision_msgs_types import VISION_MSGS_DEFINITIONS

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
DETECTION_ARRAY_TYPE = "vision_msgs/msg/Detection2DArray"
POINTCLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


class BagError(ValueError):
    """A bag (or a topic in it) that cannot be read as asked; the text names the path or topic and the fix."""


@dataclass(frozen=True)
class TopicInfo:
    """A topic of the bag: its name, its one message type and its message count in the storage files."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagMessage:
    """One message in bag order. ``msg`` is the rosbags message object, or None when it could not be
    deserialised (``error`` then says why); ``log_time_ns`` is the bag's receive time in nanoseconds."""

    topic: str
    msgtype: str
    log_time_ns: int
    msg: object
    error: str | None = None


def _qos_key(connection) -> tuple:
    # rosbags matches a directory's connections to the storage's by (topic, type, ext incl. QoS)
    return connection.topic, connection.msgtype, repr(connection.ext)


def _metadata_storage_files(directory: Path) -> list[Path]:
    """The storage files metadata.yaml lists, in its order (relative names resolved in the directory)."""
    import yaml

    try:
        info = yaml.safe_load((directory / "metadata.yaml").read_text(encoding="utf-8"))
        names = info["rosbag2_bagfile_information"]["relative_file_paths"]
    except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
        raise BagError(f"{directory / 'metadata.yaml'} is not a rosbag2 metadata file ({error}): fix it, or "
                       "pass the storage file (.mcap / .db3) itself") from error
    return [directory / Path(str(name)).name for name in names]


def _storage_files_without_metadata(directory: Path) -> list[Path]:
    files = sorted(p for p in directory.iterdir() if p.suffix in STORAGE_SUFFIXES and p.is_file())
    if not files:
        raise BagError(f"bag directory {directory} has neither a metadata.yaml nor any .mcap / .db3 storage "
                       "file: pass a rosbag2 bag directory or a storage file")
    return files


def _open_rosbags_reader(path: Path):
    from rosbags.rosbag2 import Reader

    try:
        reader = Reader(path)
        reader.open()
    except Exception as error:  # rosbags raises ReaderError, sqlite/apsw and YAML errors for broken files
        hint = ""
        text = str(error)
        if "magic" in text or "malformed" in text or "truncated" in text.lower():
            repair = "`mcap recover IN -o OUT.mcap`" if path.suffix == ".mcap" else "`sqlite3 IN .recover`"
            hint = (" - the file is truncated or damaged (a recorder killed before it closed the bag leaves "
                    f"it so): repair it, e.g. with {repair}, and retry")
        raise BagError(f"cannot open bag {path}: {text}{hint}") from error
    return reader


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


class BagReader:
    """An open bag: topics, notes about what was found, and messages in bag (log-time) order.

    path: a rosbag2 bag directory (with or without metadata.yaml) or a single .mcap / .db3 file.
    Raises BagError for a missing path, an unrecognised file, or a bag that cannot be opened.
    Use as a context manager or call ``close``.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.notes: list[str] = []
        self.qos_mismatch = False
        self._readers: list = []
        self._reader_paths: list[Path] = []
        try:
            self._open()
        except BaseException:
            self.close()
            raise
        connections = [c for r in self._readers for c in r.connections]
        self.typestore, self.unknown_types = build_typestore(connections)
        self.topics = self._collect_topics(connections)

    # -- opening --------------------------------------------------------------------------------------
    def _open(self) -> None:
        path = self.path
        if not path.exists():
            raise BagError(f"bag path {path} does not exist: pass a rosbag2 bag directory or a .mcap / .db3 "
                           "storage file")
        if path.is_file():
            if path.name == "metadata.yaml":
                raise BagError(f"{path} is a bag's metadata file: pass its directory {path.parent} instead")
            if path.suffix not in STORAGE_SUFFIXES:
                raise BagError(f"{path} is not a bag: expected a directory or a file ending in "
                               f"{' or '.join(STORAGE_SUFFIXES)}")
            self.storage_files = [path]
            self._readers = [_open_rosbags_reader(path)]
            return
        if not (path / "metadata.yaml").is_file():
            self.storage_files = _storage_files_without_metadata(path)
            self.notes.append(f"{path} has no metadata.yaml: read {len(self.storage_files)} storage file(s) "
                              "directly")
            self._readers = [_open_rosbags_reader(p) for p in self.storage_files]
            return
        self._open_directory(path)

    def _open_directory(self, path: Path) -> None:
        directory = _open_rosbags_reader(path)
        files = _metadata_storage_files(path)
        if directory.compression_mode:
            # compressed bags must be read through the directory reader (it decompresses)
            self.storage_files = files
            self._readers = [directory]
            self._reader_paths = [path]
            self.notes.append(f"{path} is compressed ({directory.compression_mode} mode): read through "
                              "metadata.yaml")
            return
        self.storage_files = files
        self._readers = [_open_rosbags_reader(p) for p in files]
        self._cross_check(directory)
        directory.close()

    def _cross_check(self, directory) -> None:
        stored = {_qos_key(c) for r in self._readers for c in r.connections}
        stored_counts: dict[str, int] = {}
        for r in self._readers:
            for c in r.connections:
                stored_counts[c.topic] = stored_counts.get(c.topic, 0) + c.msgcount
        mismatched = sorted({c.topic for c in directory.connections
                             if c.msgcount > 0 and _qos_key(c) not in stored})
        if mismatched:
            self.qos_mismatch = True
            self.notes.append(
                f"metadata.yaml of {self.path} describes the QoS of {', '.join(mismatched)} differently from "
                "the storage file (rosbags 0.11.9 would then yield no messages for the directory): read the "
                "storage file(s) directly instead")
        for c in directory.connections:
            have = stored_counts.get(c.topic, 0)
            if c.msgcount > have:
                self.notes.append(f"metadata.yaml counts {c.msgcount} messages on {c.topic}, the storage "
                                  f"holds {have} (stale metadata or a truncated file)")

    def _collect_topics(self, connections) -> dict[str, TopicInfo]:
        types: dict[str, set] = {}
        counts: dict[str, int] = {}
        for c in connections:
            types.setdefault(c.topic, set()).add(c.msgtype)
            counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
        topics = {}
        for name in sorted(types):
            if len(types[name]) > 1:
                self.notes.append(f"topic {name} carries several types {sorted(types[name])}: ignored")
                continue
            topics[name] = TopicInfo(name, next(iter(types[name])), counts[name])
        return topics

    # -- queries ----------------------------------------------------------------------------------------
    @property
    def storage_ids(self) -> list[str]:
        """Storage plugin of each storage file ("mcap" or "sqlite3")."""
        return [STORAGE_SUFFIXES.get(Path(p).suffix, "?") for p in self.storage_files]

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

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

    # -- messages ---------------------------------------------------------------------------------------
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
        for reader, path in zip(self._readers, self._reader_paths or self.storage_files):
            connections = [c for c in reader.connections if c.topic in wanted]
            if connections:
                generators.append(_guarded(reader.messages(connections=connections), path))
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
        readers, self._readers = self._readers, []
        for reader in readers:
            try:
                reader.close()
            except Exception:  # closing a half-opened reader must not hide the original error
                pass

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _guarded(generator, path: Path):
    """Re-raise a storage error in the middle of a file as BagError naming the file and how far it got."""
    count = 0
    try:
        for item in generator:
            count += 1
            yield item
    except BagError:
        raise
    except Exception as error:  # apsw.CorruptError, ReaderError, struct errors of truncated files
        raise BagError(f"reading {path} failed after {count} messages ({type(error).__name__}: {error}): "
                       "the file is truncated or corrupt") from error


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


def open_bag(path) -> BagReader:
    """Open a bag directory or storage file (see ``BagReader``)."""
    return BagReader(path)
