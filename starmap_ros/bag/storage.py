"""Finding and opening a bag's storage files: a bag directory or a single ``.mcap`` / ``.db3`` file.

Bags are often copied without their metadata.yaml, or written by tools other than rosbag2, so the storage
files are what gets read: a directory's metadata.yaml is parsed and cross-checked, then its storage files are
opened directly. That also avoids a rosbags 0.11.9 pitfall: a bag *directory* whose metadata.yaml QoS strings
differ from the storage file's reports messages but yields none (rosbags matches connections by QoS). The
mismatch is detected and noted; a compressed bag must go through the directory reader (it decompresses).
Storage errors part-way through a file become ``BagError`` naming the file and how far reading got.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

STORAGE_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3"}


class BagError(ValueError):
    """A bag (or a topic in it) that cannot be read as asked; the text names the path or topic and the fix."""


@dataclass
class OpenedStorage:
    """The open rosbags readers of a bag. storage_files: the files (as metadata.yaml lists them, or found);
    readers: one per storage file, or the directory reader of a compressed bag; reader_paths: the path each
    reader reads; notes: what was found (no metadata, QoS mismatch, stale counts); qos_mismatch: the
    directory's metadata.yaml QoS differs from the storage file's."""

    storage_files: list[Path] = field(default_factory=list)
    readers: list = field(default_factory=list)
    reader_paths: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    qos_mismatch: bool = False

    def close(self) -> None:
        readers, self.readers = self.readers, []
        for reader in readers:
            try:
                reader.close()
            except Exception:  # closing a half-opened reader must not hide the original error
                pass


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


def open_rosbags_reader(path: Path):
    """An open rosbags ``Reader`` of a directory or storage file; BagError (with a repair hint) otherwise."""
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


def open_storage(path: Path) -> OpenedStorage:
    """Open the storage of ``path`` (see the module doc); BagError for a missing path or unknown file."""
    if not path.exists():
        raise BagError(f"bag path {path} does not exist: pass a rosbag2 bag directory or a .mcap / .db3 "
                       "storage file")
    opened = OpenedStorage()
    try:
        if path.is_file():
            if path.name == "metadata.yaml":
                raise BagError(f"{path} is a bag's metadata file: pass its directory {path.parent} instead")
            if path.suffix not in STORAGE_SUFFIXES:
                raise BagError(f"{path} is not a bag: expected a directory or a file ending in "
                               f"{' or '.join(STORAGE_SUFFIXES)}")
            opened.storage_files = [path]
            opened.readers = [open_rosbags_reader(path)]
        elif not (path / "metadata.yaml").is_file():
            opened.storage_files = _storage_files_without_metadata(path)
            opened.notes.append(f"{path} has no metadata.yaml: read {len(opened.storage_files)} storage "
                                "file(s) directly")
            opened.readers = [open_rosbags_reader(p) for p in opened.storage_files]
        else:
            _open_directory(path, opened)
    except BaseException:
        opened.close()
        raise
    opened.reader_paths = opened.reader_paths or list(opened.storage_files)
    return opened


def _open_directory(path: Path, opened: OpenedStorage) -> None:
    directory = open_rosbags_reader(path)
    opened.storage_files = _metadata_storage_files(path)
    if directory.compression_mode:
        # compressed bags must be read through the directory reader (it decompresses)
        opened.readers, opened.reader_paths = [directory], [path]
        opened.notes.append(f"{path} is compressed ({directory.compression_mode} mode): read through "
                            "metadata.yaml")
        return
    try:
        opened.readers = [open_rosbags_reader(p) for p in opened.storage_files]
        _cross_check(path, directory, opened)
    finally:
        directory.close()


def _cross_check(path: Path, directory, opened: OpenedStorage) -> None:
    stored = {_qos_key(c) for r in opened.readers for c in r.connections}
    stored_counts: dict[str, int] = {}
    for r in opened.readers:
        for c in r.connections:
            stored_counts[c.topic] = stored_counts.get(c.topic, 0) + c.msgcount
    mismatched = sorted({c.topic for c in directory.connections
                         if c.msgcount > 0 and _qos_key(c) not in stored})
    if mismatched:
        opened.qos_mismatch = True
        opened.notes.append(
            f"metadata.yaml of {path} describes the QoS of {', '.join(mismatched)} differently from the "
            "storage file (rosbags 0.11.9 would then yield no messages for the directory): read the storage "
            "file(s) directly instead")
    for c in directory.connections:
        have = stored_counts.get(c.topic, 0)
        if c.msgcount > have:
            opened.notes.append(f"metadata.yaml counts {c.msgcount} messages on {c.topic}, the storage "
                                f"holds {have} (stale metadata or a truncated file)")


def guarded(generator, path: Path):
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
