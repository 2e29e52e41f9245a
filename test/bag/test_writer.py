"""Atomic outputs: complete bags and folders appear only at the end; failures leave nothing that looks
done."""

from __future__ import annotations

import pytest

from starmap_ros.bag import messages
from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.writer import BagWriteError, BagWriter, atomic_directory, partial_path
from starmap_ros.ros.vision_msgs_types import vision_msgs_typestore


@pytest.fixture(scope="module")
def typestore():
    return vision_msgs_typestore()


def _write_poses(writer, typestore, count):
    writer.add_topic("/poses", "geometry_msgs/msg/PoseArray")
    for i in range(count):
        hdr = messages.header(typestore, 1000 + i)
        poses = messages.pose_array(typestore, hdr, [(0.0, 0.0, 0.0, 1.0)] * (i + 1))
        writer.write("/poses", 1000 + i, poses)


@pytest.mark.parametrize("storage,suffix", [("mcap", ".mcap"), ("sqlite3", ".db3")])
def test_bag_round_trip_and_clean_names(tmp_path, typestore, storage, suffix):
    out = tmp_path / "bag"
    with BagWriter(out, typestore, storage) as writer:
        _write_poses(writer, typestore, 3)
        writer.set_custom_data("class_names", "a,b")
        assert not out.exists() and partial_path(out).is_dir()
    assert not partial_path(out).exists()
    assert sorted(p.name for p in out.iterdir()) == sorted(["metadata.yaml", "bag" + suffix])
    with BagReader(out) as reader:
        sizes = [len(m.msg.poses) for m in reader.messages(["/poses"])]
    assert sizes == [1, 2, 3] and reader.storage_ids == [storage]
    assert "class_names: a,b" in (out / "metadata.yaml").read_text()


def test_failed_write_leaves_nothing(tmp_path, typestore):
    out = tmp_path / "bag"
    with pytest.raises(RuntimeError, match="boom"):
        with BagWriter(out, typestore, "mcap") as writer:
            _write_poses(writer, typestore, 2)
            raise RuntimeError("boom")
    assert not out.exists() and not partial_path(out).exists()


def test_existing_output_needs_overwrite_and_stale_partial_is_replaced(tmp_path, typestore):
    out = tmp_path / "bag"
    with BagWriter(out, typestore, "mcap") as writer:
        _write_poses(writer, typestore, 1)
    with pytest.raises(BagWriteError, match="exists already"):
        BagWriter(out, typestore, "mcap")
    partial_path(out).mkdir()  # as a killed run would leave it
    (partial_path(out) / "junk").write_text("x")
    with BagWriter(out, typestore, "sqlite3", overwrite=True) as writer:
        _write_poses(writer, typestore, 4)
    with BagReader(out) as reader:
        assert reader.topics["/poses"].count == 4 and reader.storage_ids == ["sqlite3"]
    assert not partial_path(out).exists()


def test_atomic_directory(tmp_path):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        with atomic_directory(out) as partial:
            (partial / "summary.json").write_text("{}")
            raise KeyboardInterrupt
    assert not out.exists() and not partial_path(out).exists()
    with atomic_directory(out) as partial:
        (partial / "summary.json").write_text("{}")
        assert not out.exists()
    assert (out / "summary.json").read_text() == "{}"
    with atomic_directory(out, overwrite=True) as partial:
        (partial / "other").write_text("1")
    assert sorted(p.name for p in out.iterdir()) == ["other"]


def test_unknown_storage_and_type(tmp_path, typestore):
    with pytest.raises(BagWriteError, match="storage must be one of"):
        BagWriter(tmp_path / "x", typestore, "ros1")
    with BagWriter(tmp_path / "y", typestore, "mcap") as writer:
        with pytest.raises(BagWriteError, match="not in the typestore"):
            writer.add_topic("/z", "nope_msgs/msg/Nope")
