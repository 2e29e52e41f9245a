"""Property-based fuzzing of every message conversion, the synchroniser, the settings and the pipeline.

Each property is run twice: in the default suite with the "starmap-ci" hypothesis profile (60 examples,
derandomised so CI is reproducible; STARMAP_FUZZ_EXAMPLES overrides the count) and behind
``@pytest.mark.long`` with "starmap-long" (5000 random examples each; ``make test-long``). The property is
always the same: the function returns a well-formed result or raises one of its documented error types
(ImageConversionError, PointCloudError, ValueError), never anything else.

A converter that always raised would pass that property, so each converter's strategy mixes arbitrary inputs
with valid ones built independently of the converter (pixel bytes laid out by hand, clouds packed with numpy's
own struct layout, settings inside the declared ranges): a valid input must convert, to the values it was built
from, and ``fuzz_pair`` also checks that at least ``min_converted`` of all generated inputs converted. The
``test_fuzz_fails_when_*`` tests show it: with the converter patched to always raise, the property fails.
"""

from __future__ import annotations

import functools
import math
import os
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from starmap_ros.core.boxes import DROP_REASONS, Boxes, validate_boxes
from starmap_ros.core.crop import crop_transform_for_box
from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.image_codec import (
    SUPPORTED_ENCODINGS,
    ImageConversionError,
    array_to_image,
    compressed_image_to_array,
    image_to_array,
    raw_image_view,
)
from starmap_ros.ros.parameters import PARAMETERS, NodeSettings
from starmap_ros.ros.pointcloud import PointCloudError, pointcloud2_to_structured, structured_to_pointcloud2
from starmap_ros.runtime.input_gate import SYNC_DROP_REASONS, LatestFrameSlot, StampSynchronizer
from starmap_ros.runtime.pipeline import STATUS_DEGENERATE, STATUS_OK, STATUS_TOO_FEW, DecodeConfig, StarMapPipeline

CI_EXAMPLES = int(os.environ.get("STARMAP_FUZZ_EXAMPLES", "60"))
LONG_EXAMPLES = 5000
_COMMON = dict(
    deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large]
)
settings.register_profile("starmap-ci", max_examples=CI_EXAMPLES, derandomize=True, **_COMMON)
settings.register_profile("starmap-long", max_examples=LONG_EXAMPLES, **_COMMON)


def fuzz_pair(strategy, check, min_converted: float | None = None):
    """(CI test, long test) running ``check`` on examples of ``strategy`` under the two profiles.

    ``check`` returns True when the input converted and False when it was rejected with a documented error;
    with ``min_converted`` the run fails unless at least that share of the generated inputs converted."""

    def build(profile: str):
        def test():
            outcomes = []

            @settings(settings.get_profile(profile))
            @given(strategy)
            def prop(example):
                outcomes.append(check(example))

            prop()
            if min_converted is not None:
                share = sum(bool(o) for o in outcomes) / max(len(outcomes), 1)
                assert share >= min_converted, (
                    f"only {share:.0%} of {len(outcomes)} generated inputs converted (at least "
                    f"{min_converted:.0%} expected): the converter rejects valid input")

        return test

    return build("starmap-ci"), pytest.mark.long(build("starmap-long"))


FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.floats(-1e4, 1e4),
    st.sampled_from([0.0, -0.5, 1e30, -1e30]),
)


# --- sensor_msgs/Image --------------------------------------------------------------------------------------
ENCODINGS = st.one_of(
    st.sampled_from(
        SUPPORTED_ENCODINGS + ("mono16", "rgb16", "16UC1", "yuv422", "bayer_rggb8", "RGB8", " bgr8 ", "")
    ),
    st.text(max_size=8),
)


def _payload(draw, size: int):
    kind = draw(st.sampled_from(["bytes", "uint8", "other_dtype", "list"]))
    raw = draw(st.binary(min_size=max(0, size - 8), max_size=size + 8))
    if kind == "uint8":
        return np.frombuffer(raw, np.uint8).copy()
    if kind == "other_dtype":
        return np.frombuffer(raw[: len(raw) // 2 * 2], np.uint16).copy()
    if kind == "list":
        return list(raw)
    return raw


@st.composite
def image_messages(draw):
    height = draw(st.one_of(st.integers(-2, 9), st.sampled_from([2**31, 2**40])))
    width = draw(st.integers(-2, 9))
    encoding = draw(ENCODINGS)
    step = draw(st.one_of(st.integers(-3, 40), st.just(max(width, 0) * 3)))
    size = max(0, min(height, 9)) * max(step, 0)
    return SimpleNamespace(
        height=height,
        width=width,
        encoding=encoding,
        step=step,
        is_bigendian=draw(st.integers(0, 1)),
        data=_payload(draw, size),
    )


#: where R, G, B (and A) sit in a pixel of each supported encoding, written out by hand ("L": one grey value)
PIXEL_LAYOUT = {"rgb8": "RGB", "bgr8": "BGR", "rgba8": "RGBA", "bgra8": "BGRA", "mono8": "L"}


@st.composite
def valid_image_messages(draw):
    """(message, the RGB array it must convert to): pixels laid out per PIXEL_LAYOUT, rows padded to step."""
    encoding = draw(st.sampled_from(sorted(PIXEL_LAYOUT)))
    height, width, pad = draw(st.integers(1, 6)), draw(st.integers(1, 6)), draw(st.integers(0, 5))
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    planes = {c: rng.integers(0, 256, (height, width), dtype=np.uint8) for c in "RGBAL"}
    pixels = np.stack([planes[c] for c in PIXEL_LAYOUT[encoding]], axis=2)
    rows = pixels.reshape(height, -1)
    step = rows.shape[1] + pad
    padded = np.concatenate([rows, np.full((height, pad), 7, np.uint8)], axis=1)
    expected = np.stack([planes["L"]] * 3 if encoding == "mono8" else [planes[c] for c in "RGB"], axis=2)
    written = draw(st.sampled_from([encoding, encoding.upper(), f" {encoding} "]))
    data = draw(st.sampled_from([padded.tobytes(), padded.reshape(-1), list(padded.reshape(-1))]))
    msg = SimpleNamespace(height=height, width=width, encoding=written, step=step,
                          is_bigendian=draw(st.integers(0, 1)), data=data)
    return msg, expected


def check_image_message(example) -> bool:
    msg, expected = example
    if expected is not None:  # valid: must convert, to the pixels it was built from
        np.testing.assert_array_equal(image_to_array(msg), expected)
        return True
    try:
        rgb = image_to_array(msg)
    except ImageConversionError:
        return False
    assert rgb.dtype == np.uint8 and rgb.shape == (msg.height, msg.width, 3)
    return True


def _with_nothing_expected(strategy):
    return strategy.map(lambda example: (example, None))


test_image_message_fuzz, test_image_message_fuzz_long = fuzz_pair(
    st.one_of(valid_image_messages(), _with_nothing_expected(image_messages())), check_image_message, 0.15
)


@st.composite
def arrays_and_encodings(draw):
    encoding = draw(st.sampled_from(SUPPORTED_ENCODINGS + ("mono16", "nv12")))
    shape = draw(st.lists(st.integers(0, 6), min_size=1, max_size=4))
    seed = draw(st.integers(0, 2**16))
    dtype = draw(st.sampled_from([np.uint8, np.uint8, np.uint16, np.float32]))
    array = np.random.default_rng(seed).integers(0, 255, shape).astype(dtype)
    return encoding, array if draw(st.booleans()) else array.T, False


@st.composite
def valid_arrays_and_encodings(draw):
    """(encoding, a uint8 array of that encoding's channel count, True): these must convert."""
    encoding = draw(st.sampled_from(sorted(PIXEL_LAYOUT)))
    channels = len(PIXEL_LAYOUT[encoding])
    shape = (draw(st.integers(1, 6)), draw(st.integers(1, 6)))
    shape += () if channels == 1 and draw(st.booleans()) else (channels,)
    return encoding, np.random.default_rng(draw(st.integers(0, 2**16))).integers(0, 256, shape, np.uint8), True


def check_array_round_trip(example) -> bool:
    encoding, array, valid = example
    try:
        msg = array_to_image(array, encoding)
    except ImageConversionError:
        assert not valid, f"a valid {array.shape} {encoding} array was rejected"
        return False
    expected = array if array.ndim == 3 else array[:, :, None]
    np.testing.assert_array_equal(raw_image_view(msg), expected)
    return True


test_array_to_image_fuzz, test_array_to_image_fuzz_long = fuzz_pair(
    st.one_of(valid_arrays_and_encodings(), arrays_and_encodings()), check_array_round_trip, 0.15
)


@st.composite
def compressed_messages(draw):
    fmt = draw(
        st.sampled_from(["jpeg", "png", "rgb8; jpeg compressed bgr8", "16UC1; compressedDepth", "tiff", ""])
    )
    if draw(st.booleans()):
        import cv2

        seed = draw(st.integers(0, 2**16))
        image = np.random.default_rng(seed).integers(0, 255, (draw(st.integers(1, 8)), 5, 3), dtype=np.uint8)
        data = cv2.imencode(".png", image)[1].tobytes()
        cut = draw(st.integers(0, len(data)))
        data = data[:cut] if draw(st.booleans()) else data
    else:
        data = draw(st.binary(max_size=200))
    return SimpleNamespace(format=fmt, data=data), None


@st.composite
def valid_compressed_messages(draw):
    """(a PNG CompressedImage, the RGB array it holds): cv2 encodes BGR, so the RGB array goes in reversed."""
    import cv2

    rgb = np.random.default_rng(draw(st.integers(0, 2**16))).integers(
        0, 256, (draw(st.integers(1, 8)), draw(st.integers(1, 8)), 3), dtype=np.uint8)
    data = cv2.imencode(".png", np.ascontiguousarray(rgb[:, :, ::-1]))[1].tobytes()
    fmt = draw(st.sampled_from(["png", "PNG", "rgb8; png compressed bgr8", ""]))
    return SimpleNamespace(format=fmt, data=data), rgb


def check_compressed(example) -> bool:
    msg, expected = example
    if expected is not None:
        np.testing.assert_array_equal(compressed_image_to_array(msg), expected)
        return True
    try:
        rgb = compressed_image_to_array(msg)
    except ImageConversionError:
        return False
    assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3
    return True


test_compressed_fuzz, test_compressed_fuzz_long = fuzz_pair(
    st.one_of(valid_compressed_messages(), compressed_messages()), check_compressed, 0.15
)


# --- sensor_msgs/PointCloud2 --------------------------------------------------------------------------------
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
        data=_payload(draw, size),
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


def check_box_table(example) -> bool:
    msg, table = example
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
@st.composite
def sync_runs(draw):
    slop = draw(st.sampled_from([0.0, 0.003, 0.02]))
    queue = draw(st.integers(1, 5))
    reset_after = draw(st.sampled_from([None, 0.05, 1.0]))
    stamp_ms = st.one_of(st.integers(0, 60), st.integers(0, 5000))
    ops = draw(st.lists(st.tuples(st.booleans(), stamp_ms), max_size=40))
    return slop, queue, reset_after, ops


def check_sync(run) -> None:
    slop, queue, reset_after, ops = run
    sync = StampSynchronizer(slop, queue, reset_after_s=reset_after)
    added, last_image = {"image": 0, "detections": 0}, -1
    for is_image, stamp_ms in ops:
        stamp = stamp_ms * 1_000_000
        added["image" if is_image else "detections"] += 1
        pairs = sync.add_image(stamp, "i") if is_image else sync.add_detections(stamp, "d")
        for pair in pairs:
            assert pair.image == "i" and pair.detections == "d"
            assert pair.stamp_ns > last_image or sync.resets, "matched images must move forward"
            last_image = pair.stamp_ns
    counters, (images, detections) = sync.counters(), sync.pending()
    assert set(counters) == set(SYNC_DROP_REASONS) | {"matched"}
    for kind, pending in (("image", images), ("detections", detections)):
        dropped = sum(v for k, v in counters.items() if k.startswith(kind + "_"))
        assert added[kind] == counters["matched"] + dropped + pending, (kind, counters, pending)


test_sync_fuzz, test_sync_fuzz_long = fuzz_pair(sync_runs(), check_sync)


def check_slot(ops) -> None:
    slot, taken = LatestFrameSlot(), 0
    for put in ops:
        if put:
            slot.put(object())
        else:
            taken += slot.take() is not None
    waiting = slot.take() is not None
    assert slot.accepted == taken + slot.dropped + waiting


test_slot_fuzz, test_slot_fuzz_long = fuzz_pair(st.lists(st.booleans(), max_size=50), check_slot)


# --- settings -----------------------------------------------------------------------------------------------
VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-5, 5000),
    FLOATS,
    st.text(max_size=10),
    st.sampled_from(["depth", "pnp", "box_table", "none", "car=1.5", "a,b", "fp32", "int8"]),
)


@st.composite
def settings_changes(draw):
    names = [p.name for p in PARAMETERS]
    return {draw(st.sampled_from(names)): draw(VALUES) for _ in range(draw(st.integers(1, 4)))}


@st.composite
def valid_settings_changes(draw):
    """Changes that keep every value inside its declared range or choices (and of the declared type)."""
    bounded = [p for p in PARAMETERS if p.limits is not None or p.choices is not None]
    changes = {}
    for spec in draw(st.lists(st.sampled_from(bounded), min_size=1, max_size=4, unique_by=lambda p: p.name)):
        if spec.choices is not None:
            changes[spec.name] = draw(st.sampled_from(spec.choices))
        elif isinstance(spec.default, float):
            changes[spec.name] = draw(st.floats(*map(float, spec.limits)))
        else:
            changes[spec.name] = draw(st.integers(*spec.limits))
    return changes, True


def check_settings(example) -> bool:
    changes, valid = example
    values = {p.name: p.default for p in PARAMETERS}
    values.update(changes)
    try:
        settings_ = NodeSettings.from_values(values)
    except ValueError as error:
        assert not valid, f"valid changes {changes} rejected: {error}"
        return False
    settings_.decode_config()
    assert all(getattr(settings_, name) == value for name, value in changes.items())
    return True


test_settings_fuzz, test_settings_fuzz_long = fuzz_pair(
    st.one_of(valid_settings_changes(), settings_changes().map(lambda c: (c, False))), check_settings, 0.15
)


# --- the pipeline -------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def _session():
    import tempfile

    from starmap_ros.runtime.session import StarMapSession
    from starmap_ros.tools.tiny_model import write_tiny_model

    folder = tempfile.mkdtemp(prefix="starmap_fuzz_")
    return StarMapSession(write_tiny_model(os.path.join(folder, "tiny.onnx")), threads=1)


class RandomRunner:
    """A model stand-in that returns arbitrary float values (NaN, inf, huge) of the right shape."""

    def __init__(self, spec, values: np.ndarray):
        self.spec, self.values = spec, values

    def run(self, batch):
        g = self.spec.output_size
        out = np.resize(self.values, (len(batch), 5, g, g)).astype(np.float32)
        return out


@st.composite
def pipeline_frames(draw):
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 255, (draw(st.integers(1, 70)), draw(st.integers(1, 70)), 3), dtype=np.uint8)
    n = draw(st.integers(0, 5))
    boxes = np.array([[draw(FLOATS) for _ in range(4)] for _ in range(n)]).reshape(n, 4)
    if n and draw(st.booleans()):  # mostly sane boxes too, so that crops and decoding run
        boxes[:, :2] = rng.uniform(-10, 60, (n, 2))
        boxes[:, 2:] = boxes[:, :2] + rng.uniform(0.5, 60, (n, 2))
    config = DecodeConfig(
        peak_threshold=draw(st.floats(0, 1)),
        crop_scale=draw(st.floats(1, 4)),
        max_detections=draw(st.integers(1, 4)),
        min_box_size=draw(st.floats(0, 10)),
        solver=draw(st.sampled_from(["depth", "pnp"])),
        max_peaks=draw(st.one_of(st.none(), st.integers(1, 20))),
    )
    values = None
    if draw(st.booleans()):
        values = np.array(draw(st.lists(FLOATS, min_size=1, max_size=30)), np.float32)
    whole = draw(st.booleans()) and n == 0
    return image, None if whole else boxes, config, values


def check_pipeline(frame) -> None:
    image, boxes, config, values = frame
    runner = _session() if values is None else RandomRunner(_session().spec, values)
    result = StarMapPipeline(runner, class_names={"0": "box"}).process(image, boxes, config)
    assert len(result.objects) == (1 if boxes is None else len(boxes))
    known = {STATUS_OK, STATUS_TOO_FEW, STATUS_DEGENERATE} | {f"rejected_box:{r}" for r in DROP_REASONS}
    for obj in result.objects:
        assert obj.status in known
        assert np.all(np.isfinite(obj.keypoints_xy)) and np.all(np.isfinite(obj.keypoint_scores))
        if obj.has_estimate:
            assert np.all(np.isfinite(obj.quaternion)) and abs(np.linalg.norm(obj.quaternion) - 1) < 1e-6


test_pipeline_fuzz, test_pipeline_fuzz_long = fuzz_pair(pipeline_frames(), check_pipeline)


# --- the properties fail for a converter that always raises -------------------------------------------------
def _always(error):
    def convert(*args, **kwargs):
        raise error("patched to reject everything")

    return convert


class _RejectingSettings:
    from_values = staticmethod(_always(ValueError))


@pytest.mark.parametrize("name, replacement, prop, error", [
    ("image_to_array", _always(ImageConversionError), test_image_message_fuzz, ImageConversionError),
    ("array_to_image", _always(ImageConversionError), test_array_to_image_fuzz, AssertionError),
    ("compressed_image_to_array", _always(ImageConversionError), test_compressed_fuzz, ImageConversionError),
    ("pointcloud2_to_structured", _always(PointCloudError), test_pointcloud_fuzz, PointCloudError),
    ("boxes_from_box_table", _always(PointCloudError), test_box_table_fuzz, PointCloudError),
    ("NodeSettings", _RejectingSettings, test_settings_fuzz, AssertionError),
])
def test_fuzz_fails_when_a_converter_always_raises(monkeypatch, name, replacement, prop, error):
    import sys

    monkeypatch.setattr(sys.modules[__name__], name, replacement)
    with pytest.raises(error):
        prop()


def test_fuzz_fails_when_too_few_inputs_convert(monkeypatch):
    """The share check alone: arbitrary inputs only (no valid branch), which mostly do not convert."""
    ci, _ = fuzz_pair(_with_nothing_expected(image_messages()), check_image_message, 0.25)
    with pytest.raises(AssertionError, match="generated inputs converted"):
        ci()
