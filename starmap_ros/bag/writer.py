"""Writing rosbag2 bags (mcap or sqlite3) and output folders atomically.

Everything is written into ``OUT.partial`` and renamed to ``OUT`` only when complete, so an interrupted run
(Ctrl-C, a crash, a full disk) never leaves something at ``OUT`` that looks finished; on an exception the
partial folder is removed, and a stale one from a killed run is replaced at the next start.

``BagWriter`` serialises rosbags message objects with the typestore it is given (the reader's, so vision_msgs
and the bag's own types can be copied through). Timestamps are the bag's log times in nanoseconds.
"""

from __future__ import annotations

import shutil
from contextlib import contextmanager
from pathlib import Path

STORAGES = ("mcap", "sqlite3")
BAG_VERSION = 9  # rosbag2 metadata version written (Jazzy writes 9; rosbags supports 8 and 9)


class BagWriteError(ValueError):
    """An output that cannot be written as asked; the text names the path and the fix."""


def bag_typestore():
    """A fresh ROS 2 Jazzy rosbags typestore with the vision_msgs types registered: the one to write new bags
    with (``BagWriter(path, bag_typestore())``), so that Detection2DArray topics serialise. Callers outside the
    ROS layer (``training.demo_bag``) take it from here rather than from ``starmap_ros.ros``."""
    from starmap_ros.ros.vision_msgs_types import vision_msgs_typestore

    return vision_msgs_typestore()


def partial_path(path: Path) -> Path:
    """Where ``path`` is built before the final rename."""
    return path.with_name(path.name + ".partial")


def _prepare(path: Path, overwrite: bool) -> Path:
    if path.exists() and not overwrite:
        raise BagWriteError(f"output {path} exists already: remove it, choose another path, or pass "
                            "--overwrite")
    if not path.parent.exists():
        path.parent.mkdir(parents=True)
    partial = partial_path(path)
    if partial.exists():  # left by a killed run: it never became complete
        shutil.rmtree(partial) if partial.is_dir() else partial.unlink()
    return partial


def _commit(partial: Path, path: Path) -> None:
    if path.exists():
        old = path.with_name(path.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        path.rename(old)
        partial.rename(path)
        shutil.rmtree(old) if old.is_dir() else old.unlink()
    else:
        partial.rename(path)


@contextmanager
def atomic_directory(path, overwrite: bool = False):
    """Yield ``PATH.partial`` (a new, empty folder) and rename it to ``PATH`` when the block succeeds.

    On any exception (KeyboardInterrupt included) the partial folder is deleted and the exception re-raised;
    an existing ``PATH`` is only replaced (with ``overwrite``) after the new one is complete.
    """
    path = Path(path)
    partial = _prepare(path, overwrite)
    partial.mkdir()
    try:
        yield partial
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    _commit(partial, path)


def storage_plugin(storage: str):
    """The rosbags StoragePlugin for "mcap" or "sqlite3"."""
    from rosbags.rosbag2 import StoragePlugin

    if storage not in STORAGES:
        raise BagWriteError(f"storage must be one of {STORAGES}, got {storage!r}")
    return StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3


def reliable_qos():
    """The QoS profile recorded for written topics: reliable, volatile, keep-last 10 (the node's outputs)."""
    from rosbags.rosbag2.metadata import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    never = QosTime(sec=0, nsec=0)
    return Qos(history=QosHistory.KEEP_LAST, depth=10, reliability=QosReliability.RELIABLE,
               durability=QosDurability.VOLATILE, deadline=never, lifespan=never,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=never,
               avoid_ros_namespace_conventions=False)


class BagWriter:
    """A rosbag2 bag written into ``path`` (a bag directory): mcap or sqlite3, atomic unless ``atomic=False``.

    Use as a context manager: the bag is closed and renamed into place when the block ends without an
    exception, and deleted otherwise. ``atomic=False`` writes straight into ``path`` (for a bag inside a
    folder that is itself built atomically, see ``atomic_directory``).
    """

    def __init__(self, path, typestore, storage: str = "mcap", atomic: bool = True, overwrite: bool = False):
        from rosbags.rosbag2 import Writer

        plugin = storage_plugin(storage)  # checked before anything is created on disk
        self.path = Path(path)
        self.typestore = typestore
        self.storage = storage
        self.atomic = atomic
        if atomic:
            # the bag is built as PATH.partial/NAME so that its storage file is already named NAME.mcap/.db3
            self._partial = _prepare(self.path, overwrite)
            self._partial.mkdir()
            self._target = self._partial / self.path.name
        else:
            if self.path.exists():
                raise BagWriteError(f"output bag {self.path} exists already")
            self._target = self.path
        self._writer = Writer(self._target, version=BAG_VERSION, storage_plugin=plugin)
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self._open = False

    def __enter__(self) -> BagWriter:
        self._writer.open()
        self._open = True
        return self

    def add_topic(self, topic: str, msgtype: str, qos=None) -> None:
        """Declare a topic (once) with its type and QoS profiles (default ``reliable_qos``)."""
        if topic in self._connections:
            return
        if msgtype not in self.typestore.types:
            raise BagWriteError(f"cannot write topic {topic}: type {msgtype} is not in the typestore")
        profiles = [reliable_qos()] if qos is None else list(qos)
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore,
                                                               offered_qos_profiles=profiles)
        self.counts[topic] = 0

    def msgtype(self, topic: str) -> str:
        """The type a declared topic was added with."""
        return self._connections[topic].msgtype

    def set_custom_data(self, key: str, value: str) -> None:
        """Store a string in the bag's metadata.yaml ``custom_data``."""
        self._writer.set_custom_data(str(key), str(value))

    def write(self, topic: str, timestamp_ns: int, msg) -> None:
        """Serialise a rosbags message and write it on a declared topic at log time ``timestamp_ns``."""
        connection = self._connections[topic]
        self.write_raw(topic, timestamp_ns, self.typestore.serialize_cdr(msg, connection.msgtype))

    def write_raw(self, topic: str, timestamp_ns: int, raw) -> None:
        """Write already serialised CDR bytes on a declared topic."""
        self._writer.write(self._connections[topic], int(timestamp_ns), raw)
        self.counts[topic] += 1

    def __exit__(self, exc_type, exc, tb) -> None:
        self._open = False
        if exc_type is None:
            self._writer.close()
            if self.atomic:
                _commit(self._target, self.path)
                self._partial.rmdir()
            return
        try:
            self._writer.abort()
        finally:
            shutil.rmtree(self._partial if self.atomic else self._target, ignore_errors=True)
