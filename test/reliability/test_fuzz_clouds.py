"""Fuzzing the cloud and box conversions: PointCloud2, box tables, Detection2DArray, box validation."""

from __future__ import annotations

import math
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import strategies as st

from starmap_ros.core.boxes import DROP_REASONS, Boxes, validate_boxes
from starmap_ros.core.crop import crop_transform_for_box
from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.pointcloud import PointCloudError, pointcloud2_to_structured, structured_to_pointcloud2
from test.reliability.fuzz_support import _EXCEPTION_GROUP, FLOATS, _always, fuzz_pair, payload


@st.composite
def pointcloud_messages(draw):
    names = st.sampled_from(["x_min", "y_min", "x_max", "y_max", "score", "class_id", "x", ""])
    fields = [
        SimpleNamespace(
            name=draw(names),
            offset=draw(st.integers(-2, 40)),
            datatype=draw(st.integers(0, 9)),
            count=draw(st.integers(-1, 3)),
        )
        for _ in range(draw(st.integers(0, 7)))
    ]
    height, width = draw(st.integers(-1, 3)), draw(st.integers(-1, 6))
    point_step = draw(st.integers(-1, 40))
    row_step = draw(st.one_of(st.integers(-1, 200), st.just(max(width, 0) * max(point_step, 0))))
    size = max(height, 0) * max(row_step, 0)
    return SimpleNamespace(
        height=height,
        width=width,
        fields=fields,
        point_step=point_step,
        row_step=row_step,
        is_bigendian=draw(st.booleans()),
        is_dense=True,
        data=payload(draw, size),
    )


#: PointCloud2 datatype codes (sensor_msgs/PointField constants INT8 = 1 ... FLOAT64 = 8), written out by hand
POINT_FIELD_CODES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


@st.composite
def valid_clouds(draw, names=None):
    """(a PointCloud2 with 1 x N points, the structured array it holds): numpy lays out each point (fields at
    increasing offsets with a gap after each, plus padding) and the message's fields describe that layout."""
    names = names or draw(st.lists(st.sampled_from("abcdefgh"), min_size=1, max_size=5, unique=True))
    kinds = [draw(st.sampled_from(sorted(POINT_FIELD_CODES))) for _ in names]
    offsets, offset = [], 0
    for kind in kinds:
        offsets.append(offset)
        offset += np.dtype(kind).itemsize + draw(st.integers(0, 3))
    dtype = np.dtype({"names": list(names), "formats": ["<" + k for k in kinds], "offsets": offsets,
                      "itemsize": offset + draw(st.integers(0, 4))})
    count = draw(st.integers(1, 5))
    raw = np.random.default_rng(draw(st.integers(0, 2**16))).integers(0, 256, count * dtype.itemsize, np.uint8)
    points = raw.view(dtype)
    fields = [SimpleNamespace(name=n, offset=o, datatype=POINT_FIELD_CODES[k], count=1)
              for n, o, k in zip(names, offsets, kinds)]
    msg = SimpleNamespace(height=1, width=count, fields=fields, point_step=dtype.itemsize,
                          row_step=count * dtype.itemsize, is_bigendian=False, is_dense=True, data=raw.tobytes())
    return msg, points


def check_pointcloud(example) -> bool:
    msg, expected = example
    if expected is not None:
        points = pointcloud2_to_structured(msg)
        assert points.dtype.names == expected.dtype.names
        for name in expected.dtype.names:
            np.testing.assert_array_equal(points[name], expected[name])
        return True
    try:
        points = pointcloud2_to_structured(msg)
    except PointCloudError:
        return False
    assert points.size == max(msg.height, 0) * max(msg.width, 0) or msg.height * msg.width == 0
    return True


ARBITRARY_CLOUDS = pointcloud_messages().map(lambda msg: (msg, None))
test_pointcloud_fuzz, test_pointcloud_fuzz_long = fuzz_pair(
    st.one_of(valid_clouds(), ARBITRARY_CLOUDS), check_pointcloud, 0.15
)


def _whole_class_ids(column) -> bool:
    """Random bytes in a float class_id column are often NaN or fractional: the converter must refuse those."""
    values = np.asarray(column)
    return values.dtype.kind != "f" or bool(np.isfinite(values).all() and (values == np.round(values)).all())


def check_box_table(example) -> bool:
    msg, table = example
    if table is not None and not _whole_class_ids(table["class_id"]):
        with pytest.raises(PointCloudError, match="class_id"):
            boxes_from_box_table(msg)
        return False
    if table is not None:  # a valid box table: its corners, scores and class ids come back
        boxes = boxes_from_box_table(msg)
        corners = np.stack([table[k].astype(np.float64) for k in ("x_min", "y_min", "x_max", "y_max")], axis=1)
        np.testing.assert_array_equal(boxes.xyxy, corners)
        assert boxes.class_ids == tuple(str(int(c)) for c in table["class_id"])
    else:
        try:
            boxes = boxes_from_box_table(msg)
        except (PointCloudError, ValueError):
            return False
    _check_validated(boxes, (48, 64), 0.0, None)
    return True


test_box_table_fuzz, test_box_table_fuzz_long = fuzz_pair(
    st.one_of(valid_clouds(("x_min", "y_min", "x_max", "y_max", "score", "class_id")), ARBITRARY_CLOUDS),
    check_box_table, 0.15,
)


@st.composite
def structured_arrays(draw):
    kinds = ["<i1", "<u1", "<i2", ">u2", "<i4", ">u4", "<f4", ">f8", "<f8"]
    count = draw(st.integers(1, 5))
    names = draw(st.lists(st.sampled_from("abcdefgh"), min_size=count, max_size=count, unique=True))
    dtype = np.dtype([(n, draw(st.sampled_from(kinds))) for n in names])
    seed = draw(st.integers(0, 2**16))
    raw = np.random.default_rng(seed).integers(
        0, 255, draw(st.integers(0, 5)) * dtype.itemsize, dtype=np.uint8
    )
    return raw.view(dtype)


def check_structured_round_trip(points) -> None:
    from std_msgs.msg import Header

    msg = structured_to_pointcloud2(points, Header())
    back = pointcloud2_to_structured(msg)
    assert back.dtype.names == points.dtype.names and back.shape == points.shape
    for name in points.dtype.names:
        np.testing.assert_array_equal(back[name], points[name])


test_structured_round_trip_fuzz, test_structured_round_trip_fuzz_long = fuzz_pair(
    structured_arrays(), check_structured_round_trip
)


# --- detections ---------------------------------------------------------------------------------------------
@st.composite
def detection_arrays(draw):
    def detection():
        results = [
            SimpleNamespace(
                hypothesis=SimpleNamespace(class_id=draw(st.text(max_size=3)), score=draw(FLOATS))
            )
            for _ in range(draw(st.integers(0, 3)))
        ]
        center = SimpleNamespace(position=SimpleNamespace(x=draw(FLOATS), y=draw(FLOATS)), theta=draw(FLOATS))
        return SimpleNamespace(
            bbox=SimpleNamespace(center=center, size_x=draw(FLOATS), size_y=draw(FLOATS)), results=results
        )

    return SimpleNamespace(detections=[detection() for _ in range(draw(st.integers(0, 6)))])


def _check_validated(boxes: Boxes, shape, min_size, max_detections) -> None:
    kept, indices, dropped = validate_boxes(boxes, shape, min_size, max_detections)
    assert len(kept) + sum(dropped.values()) == len(boxes) and set(dropped) == set(DROP_REASONS)
    assert list(indices) == sorted(indices) and (max_detections is None or len(kept) <= max_detections)
    for box in kept.xyxy:
        transform = crop_transform_for_box(box, 16, 1.5, shape)  # a kept box can always be cropped
        assert math.isfinite(transform.side) and transform.side > 0


def check_detection_array(msg) -> None:
    _check_validated(boxes_from_detection2d_array(msg), (48, 64), 2.0, 3)


test_detection_array_fuzz, test_detection_array_fuzz_long = fuzz_pair(
    detection_arrays(), check_detection_array
)


@st.composite
def box_sets(draw):
    n = draw(st.integers(0, 8))
    xyxy = np.array([[draw(FLOATS) for _ in range(4)] for _ in range(n)]).reshape(n, 4)
    scores = np.array([draw(FLOATS) for _ in range(n)])
    shape = (draw(st.integers(1, 100)), draw(st.integers(1, 100)), 3)
    return (
        Boxes(xyxy, scores, ("0",) * n),
        shape,
        draw(st.floats(0, 20)),
        draw(st.one_of(st.none(), st.integers(1, 5))),
    )


test_validate_boxes_fuzz, test_validate_boxes_fuzz_long = fuzz_pair(
    box_sets(), lambda e: _check_validated(*e)
)


# --- synchroniser and frame slot ----------------------------------------------------------------------------


@pytest.mark.parametrize("name, replacement, prop, error", [
    ("pointcloud2_to_structured", _always(PointCloudError), test_pointcloud_fuzz, PointCloudError),
    ("boxes_from_box_table", _always(PointCloudError), test_box_table_fuzz,
     (PointCloudError, AssertionError, _EXCEPTION_GROUP)),  # hypothesis may report both failures at once
])
def test_fuzz_fails_when_a_converter_always_raises(monkeypatch, name, replacement, prop, error):
    monkeypatch.setattr(sys.modules[__name__], name, replacement)
    with pytest.raises(error):
        prop()
