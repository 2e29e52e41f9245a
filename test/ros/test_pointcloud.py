"""Structured arrays <-> sensor_msgs/PointCloud2 record arrays, rclpy and rosbags messages."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2 as RclpyPointCloud2
from sensor_msgs.msg import PointField as RclpyPointField
from std_msgs.msg import Header as RclpyHeader

from starmap_ros.ros.pointcloud import (
    BOX_TABLE_DTYPE,
    KEYPOINT_DTYPE,
    PointCloudError,
    pointcloud2_dtype,
    pointcloud2_to_structured,
    structured_to_pointcloud2,
)
from test.ros.vision_msgs_defs import cdr_round_trip, make_header, typestore

ALL_TYPES = np.dtype([("a", "i1"), ("b", "u1"), ("c", "<i2"), ("d", "<u2"), ("e", "<i4"), ("f", "<u4"),
                      ("g", "<f4"), ("h", "<f8")])


def rosbags_classes():
    types = typestore().types
    return types["sensor_msgs/msg/PointCloud2"], types["sensor_msgs/msg/PointField"]


def extreme_records() -> np.ndarray:
    rec = np.zeros(3, dtype=ALL_TYPES)
    for name in ALL_TYPES.names:
        kind = ALL_TYPES[name]
        info = np.finfo(kind) if kind.kind == "f" else np.iinfo(kind)
        rec[name] = [info.min, info.max, 1]
    return rec


def assert_records_equal(actual: np.ndarray, expected: np.ndarray):
    assert actual.dtype.names == expected.dtype.names
    assert actual.shape == expected.shape
    for name in expected.dtype.names:
        np.testing.assert_array_equal(actual[name], expected[name])


def keypoint_records(n: int) -> np.ndarray:
    rng = np.random.default_rng(n)
    rec = np.zeros(n, dtype=KEYPOINT_DTYPE)
    rec["object_index"] = np.arange(n) // 2
    rec["keypoint_id"] = rng.integers(-1, 10, n)
    for name in ("u", "v", "score", "depth", "canview_x", "canview_y", "canview_z", "x", "y", "z"):
        rec[name] = rng.normal(size=n)
    return rec


def test_keypoint_layout_is_packed_and_named_as_designed():
    msg = structured_to_pointcloud2(keypoint_records(4), RclpyHeader(frame_id="cam"))
    assert isinstance(msg, RclpyPointCloud2)
    assert [f.name for f in msg.fields] == ["object_index", "keypoint_id", "u", "v", "score", "depth",
                                            "canview_x", "canview_y", "canview_z", "x", "y", "z"]
    assert [f.offset for f in msg.fields] == list(range(0, 48, 4))
    assert [f.datatype for f in msg.fields] == [RclpyPointField.INT32] * 2 + [RclpyPointField.FLOAT32] * 10
    assert (msg.height, msg.width, msg.point_step, msg.row_step) == (1, 4, 48, 192)
    assert msg.is_bigendian is False and msg.is_dense is True and msg.header.frame_id == "cam"


@pytest.mark.parametrize("dtype,n", [(KEYPOINT_DTYPE, 5), (BOX_TABLE_DTYPE, 3), (ALL_TYPES, 0)])
def test_round_trip_rclpy(dtype, n):
    rec = keypoint_records(n) if dtype == KEYPOINT_DTYPE else np.arange(n * dtype.itemsize, dtype=np.uint8
                                                                        ).view(dtype).copy()
    if dtype == BOX_TABLE_DTYPE:
        rec["score"] = [0.5, 0.25, 1.0]
    back = pointcloud2_to_structured(structured_to_pointcloud2(rec, RclpyHeader()))
    assert_records_equal(back, rec)


def test_every_field_type_keeps_its_extremes_rclpy_and_rosbags():
    rec = extreme_records()
    cloud_type, field_type = rosbags_classes()
    for msg in (structured_to_pointcloud2(rec, RclpyHeader()),
                cdr_round_trip(structured_to_pointcloud2(rec, make_header(9), cloud_type, field_type),
                               "sensor_msgs/msg/PointCloud2")):
        assert [f.datatype for f in msg.fields] == list(range(1, 9))
        assert_records_equal(pointcloud2_to_structured(msg), rec)


def test_rosbags_message_keeps_header_and_numpy_data():
    cloud_type, field_type = rosbags_classes()
    msg = cdr_round_trip(structured_to_pointcloud2(keypoint_records(3), make_header(2_000_000_001, "f"),
                                                   cloud_type, field_type), "sensor_msgs/msg/PointCloud2")
    assert isinstance(msg.data, np.ndarray)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (2, 1, "f")
    assert_records_equal(pointcloud2_to_structured(msg), keypoint_records(3))


def test_rosbags_class_needs_its_field_class():
    with pytest.raises(PointCloudError, match="field_type="):
        structured_to_pointcloud2(keypoint_records(1), make_header(), rosbags_classes()[0])


def test_empty_cloud_keeps_fields():
    msg = structured_to_pointcloud2(np.zeros(0, dtype=KEYPOINT_DTYPE), RclpyHeader())
    assert (msg.width, msg.height, len(msg.data), len(msg.fields)) == (0, 1, 0, 12)
    back = pointcloud2_to_structured(msg)
    assert back.shape == (0,) and back.dtype.names == KEYPOINT_DTYPE.names


def test_counts_and_padding_in_the_dtype_survive():
    dtype = np.dtype({"names": ["x", "rgb", "id"], "formats": ["<f4", ("u1", (3,)), "<u2"],
                      "offsets": [0, 8, 12], "itemsize": 20})
    rec = np.zeros(2, dtype=dtype)
    rec["x"], rec["rgb"], rec["id"] = [1.5, -2.0], [[1, 2, 3], [4, 5, 6]], [7, 65535]
    msg = structured_to_pointcloud2(rec, RclpyHeader())
    assert msg.point_step == 20 and [(f.name, f.offset, f.count) for f in msg.fields] == [
        ("x", 0, 1), ("rgb", 8, 3), ("id", 12, 1)]
    back = pointcloud2_to_structured(msg)
    assert_records_equal(back, rec)
    assert back.dtype.fields["id"][1] == 12


def test_big_endian_input_array_is_written_little_endian():
    rec = keypoint_records(3)
    big = rec.astype(KEYPOINT_DTYPE.newbyteorder(">"))
    msg = structured_to_pointcloud2(big, RclpyHeader())
    assert msg.is_bigendian is False
    assert bytes(msg.data) == rec.tobytes()
    assert_records_equal(pointcloud2_to_structured(msg), rec)


def hand_built_cloud(rec: np.ndarray, big_endian: bool, row_pad: int = 0, height: int = 1):
    """A duck-typed PointCloud2 written byte by byte from ``rec`` ((H, W) when height > 1)."""
    order = ">" if big_endian else "<"
    rows = rec.reshape(height, -1).astype(rec.dtype.newbyteorder(order))
    width = rows.shape[1]
    point_step = rec.dtype.itemsize
    data = b"".join(row.tobytes() + b"\xee" * row_pad for row in rows)
    codes = {"i4": 5, "f4": 7, "f8": 8, "u1": 2}
    fields = [SimpleNamespace(name=n, offset=rec.dtype.fields[n][1], datatype=codes[rec.dtype[n].str[1:]],
                              count=1) for n in rec.dtype.names]
    return SimpleNamespace(height=height, width=width, fields=fields, is_bigendian=big_endian,
                           point_step=point_step, row_step=width * point_step + row_pad, data=data,
                           is_dense=True)


@pytest.mark.parametrize("big_endian", [False, True])
def test_reads_big_and_little_endian_messages(big_endian):
    rec = keypoint_records(4)
    back = pointcloud2_to_structured(hand_built_cloud(rec, big_endian))
    assert_records_equal(back, rec)
    assert back.dtype["u"].str == (">f4" if big_endian else "<f4")


def test_organised_cloud_with_row_padding():
    rec = keypoint_records(6).reshape(2, 3)
    msg = hand_built_cloud(rec, big_endian=False, row_pad=7, height=2)
    back = pointcloud2_to_structured(msg)
    assert back.shape == (2, 3)
    assert_records_equal(back, rec)
    rebuilt = structured_to_pointcloud2(back, RclpyHeader())
    assert (rebuilt.height, rebuilt.width, rebuilt.row_step) == (2, 3, 3 * 48)
    assert_records_equal(pointcloud2_to_structured(rebuilt), rec)


def test_result_is_a_read_only_view():
    msg = structured_to_pointcloud2(keypoint_records(2), RclpyHeader())
    back = pointcloud2_to_structured(msg)
    assert np.shares_memory(back, np.frombuffer(msg.data, dtype=np.uint8))
    with pytest.raises(ValueError):
        back["u"][0] = 3.0


def test_is_dense_reports_non_finite_floats():
    rec = keypoint_records(2)
    rec["depth"][1] = np.nan
    assert structured_to_pointcloud2(rec, RclpyHeader()).is_dense is False


@pytest.mark.parametrize("dtype,match", [
    (np.dtype([("flag", "?")]), "cannot carry"),
    (np.dtype([("big", "<i8")]), "cannot carry"),
    (np.dtype([("c", "<c8")]), "cannot carry"),
    (np.dtype([("m", "<f4", (2, 2))]), "nested"),
    (np.dtype([("s", [("x", "<f4")])]), "nested"),
])
def test_unsupported_fields_are_rejected(dtype, match):
    with pytest.raises(PointCloudError, match=match):
        structured_to_pointcloud2(np.zeros(1, dtype=dtype), RclpyHeader())


def test_bad_arrays_are_rejected():
    with pytest.raises(PointCloudError, match="structured"):
        structured_to_pointcloud2(np.zeros(3, dtype=np.float32), RclpyHeader())
    with pytest.raises(PointCloudError, match="1-D"):
        structured_to_pointcloud2(np.zeros((1, 1, 1), dtype=KEYPOINT_DTYPE), RclpyHeader())


def test_bad_messages_are_rejected_with_the_field_named():
    good = hand_built_cloud(keypoint_records(2), big_endian=False)
    short = SimpleNamespace(**{**vars(good), "data": good.data[:-1]})
    with pytest.raises(PointCloudError, match=r"95 bytes.*height\*row_step = 1\*96 = 96"):
        pointcloud2_to_structured(short)
    narrow = SimpleNamespace(**{**vars(good), "row_step": 71})
    with pytest.raises(PointCloudError, match="row_step=71"):
        pointcloud2_to_structured(narrow)
    tight = SimpleNamespace(**{**vars(good), "point_step": 34})
    with pytest.raises(PointCloudError, match="does not fit in point_step=34"):
        pointcloud2_dtype(tight)
    unknown = SimpleNamespace(**{**vars(good), "fields": [SimpleNamespace(name="x", offset=0, datatype=9,
                                                                          count=1)]})
    with pytest.raises(PointCloudError, match="unknown datatype 9"):
        pointcloud2_to_structured(unknown)
    twice = SimpleNamespace(**{**vars(good), "fields": good.fields[:1] * 2})
    with pytest.raises(PointCloudError, match="two fields named 'object_index'"):
        pointcloud2_to_structured(twice)
    with pytest.raises(PointCloudError, match="without 'fields'"):
        pointcloud2_to_structured(SimpleNamespace(height=1, width=1))
