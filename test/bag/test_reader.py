"""Bag reading: real rosbag2 fixtures (no image topic, metadata QoS mismatch), storage files without metadata,
topic selection, unknown types, truncated files."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.storage import BagError
from starmap_ros.bag.topics import select_detections_topic
from test.bag.bag_factory import DETECTIONS_TOPIC, IMAGE_TOPIC, make_scenes, storage_file, write_bag

FIXTURES = Path(__file__).resolve().parents[2] / ".." / "shared" / "fixtures" / "rosbag2"
needs_fixtures = pytest.mark.skipif(not FIXTURES.is_dir(),
                                    reason=f"real bag fixtures not found at {FIXTURES}")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


@needs_fixtures
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_fixture_directory_qos_mismatch_is_detected_and_messages_still_read(storage):
    with BagReader(FIXTURES / storage / "talker") as reader:
        assert reader.qos_mismatch
        assert any("QoS" in note and "/topic" in note for note in reader.notes)
        assert reader.topics["/topic"].msgtype == "std_msgs/msg/String"
        texts = [m.msg.data for m in reader.messages(["/topic"])]
    assert len(texts) == 10 and all(isinstance(t, str) and t for t in texts)


@needs_fixtures
def test_fixture_storage_file_opens_without_notes():
    with BagReader(FIXTURES / "mcap" / "talker" / "talker.mcap") as reader:
        assert not reader.qos_mismatch and reader.notes == []
        assert sum(1 for _ in reader.messages(["/rosout", "/topic"])) == 20


@needs_fixtures
@pytest.mark.parametrize("bag", ["mcap/talker", "sqlite3/cdr_test/cdr_test_0.db3"])
def test_fixture_without_image_topic_says_so_and_lists_topics(bag):
    with BagReader(FIXTURES / bag) as reader:
        with pytest.raises(BagError, match="has no image topic") as info:
            reader.select_topic(None, IMAGE_TYPES, "image", "--image-topic")
    assert "/rosout" in str(info.value) or "/array_topic" in str(info.value)


@needs_fixtures
def test_fixture_types_defined_only_in_the_bag_are_read():
    with BagReader(FIXTURES / "mcap" / "cdr_test") as reader:
        assert reader.unknown_types == {}
        first = next(iter(reader.messages(["/test_topic"])))
    assert first.msg is not None and first.msgtype == "test_msgs/msg/BasicTypes"


def test_missing_path_and_non_bag_files(tmp_path):
    with pytest.raises(BagError, match="does not exist"):
        BagReader(tmp_path / "nope")
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(BagError, match="not a bag"):
        BagReader(tmp_path / "notes.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="neither a metadata.yaml"):
        BagReader(tmp_path / "empty")


def test_storage_file_copied_without_metadata(tmp_path):
    bag = write_bag(tmp_path / "b", make_scenes(2))
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(storage_file(bag), bare / "copy.mcap")
    for path in (bare, bare / "copy.mcap"):
        with BagReader(path) as reader:
            assert reader.topics[IMAGE_TOPIC].count == 2
            assert sum(1 for _ in reader.messages([IMAGE_TOPIC, DETECTIONS_TOPIC])) == 4
    with BagReader(bare) as reader:
        assert any("no metadata.yaml" in note for note in reader.notes)


def test_several_candidates_need_a_flag(tmp_path):
    bag = write_bag(tmp_path / "b", make_scenes(1))
    with BagReader(bag) as reader:
        with pytest.raises(BagError, match="several detections topics") as info:
            reader.select_topic(None, ("vision_msgs/msg/Detection2DArray", "sensor_msgs/msg/PointCloud2"),
                                "detections", "--detections-topic")
        assert "--detections-topic" in str(info.value) and "/gt/keypoints" in str(info.value)
        # the box-table check leaves only the real detections topic
        assert select_detections_topic(reader, None) == DETECTIONS_TOPIC
        with pytest.raises(BagError, match="without the box-table fields"):
            select_detections_topic(reader, "/gt/keypoints")
        with pytest.raises(BagError, match="no such topic"):
            reader.select_topic("/nope", IMAGE_TYPES, "image", "--image-topic")


def test_unknown_type_without_definition(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = tmp_path / "unknown"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/thing", "my_msgs/msg/Thing", msgdef="", rihs01="RIHS01_" + "0" * 64)
        writer.write(conn, 1, b"\x00\x01\x00\x00")
    with BagReader(path) as reader:
        assert "my_msgs/msg/Thing" in reader.unknown_types
        with pytest.raises(BagError, match="my_msgs/msg/Thing is not a ROS 2 Jazzy standard type"):
            list(reader.messages(["/thing"]))


@pytest.mark.parametrize("storage,cut", [("mcap", 0.6), ("sqlite3", 0.3)])
def test_truncated_files_raise_a_clear_error(tmp_path, storage, cut):
    bag = write_bag(tmp_path / "b", make_scenes(6), storage=storage)
    source = storage_file(bag)
    broken = tmp_path / ("broken" + source.suffix)
    data = source.read_bytes()
    broken.write_bytes(data[:int(len(data) * cut)])
    with pytest.raises(BagError, match="truncated|corrupt|malformed"):
        with BagReader(broken) as reader:
            list(reader.messages([IMAGE_TOPIC]))
