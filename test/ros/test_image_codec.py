"""sensor_msgs/Image and CompressedImage <-> numpy on rclpy and rosbags messages."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CompressedImage as RclpyCompressedImage
from sensor_msgs.msg import Image as RclpyImage
from std_msgs.msg import Header as RclpyHeader

from starmap_ros.ros.image_codec import (
    SUPPORTED_ENCODINGS,
    ImageConversionError,
    array_to_image,
    compress_image,
    compressed_image_to_array,
    encoding_channels,
    image_to_array,
    raw_image_view,
)
from test.ros.vision_msgs_defs import cdr_round_trip, make_header, typestore

CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}


def expected_rgb(raw: np.ndarray, encoding: str) -> np.ndarray:
    """RGB written out per encoding, independently of the module's channel table."""
    if encoding == "mono8":
        return np.concatenate([raw, raw, raw], axis=2)
    if encoding.startswith("bgr"):
        return np.stack([raw[:, :, 2], raw[:, :, 1], raw[:, :, 0]], axis=2)
    return raw[:, :, :3]


def random_pixels(rng, height, width, channels):
    return rng.integers(0, 256, size=(height, width, channels), dtype=np.uint8)


def rosbags_image(raw: np.ndarray, encoding: str, stamp_ns: int = 5):
    """A rosbags Image, serialised and deserialised so ``data`` is what a bag reader returns."""
    msg = array_to_image(raw, encoding, header=make_header(stamp_ns),
                         msg_type=typestore().types["sensor_msgs/msg/Image"])
    return cdr_round_trip(msg, "sensor_msgs/msg/Image")


def padded_message(raw: np.ndarray, encoding: str, pad: int, big_endian: int = 0, filler: int = 255):
    """A duck-typed Image whose rows carry ``pad`` extra bytes of ``filler``."""
    height, width, channels = raw.shape
    rows = np.full((height, width * channels + pad), filler, dtype=np.uint8)
    rows[:, :width * channels] = raw.reshape(height, -1)
    return SimpleNamespace(height=height, width=width, encoding=encoding, is_bigendian=big_endian,
                           step=width * channels + pad, data=rows.tobytes())


@pytest.mark.parametrize("encoding", SUPPORTED_ENCODINGS)
def test_round_trip_rclpy_every_encoding(encoding):
    rng = np.random.default_rng(1)
    raw = random_pixels(rng, 5, 7, CHANNELS[encoding])
    msg = array_to_image(raw, encoding)
    assert isinstance(msg, RclpyImage)
    assert (msg.height, msg.width, msg.step, msg.encoding) == (5, 7, 7 * CHANNELS[encoding], encoding)
    np.testing.assert_array_equal(raw_image_view(msg), raw)
    rgb = image_to_array(msg)
    assert rgb.shape == (5, 7, 3) and rgb.dtype == np.uint8
    np.testing.assert_array_equal(rgb, expected_rgb(raw, encoding))


@pytest.mark.parametrize("encoding", SUPPORTED_ENCODINGS)
def test_round_trip_rosbags_every_encoding(encoding):
    rng = np.random.default_rng(2)
    raw = random_pixels(rng, 4, 9, CHANNELS[encoding])
    msg = rosbags_image(raw, encoding, stamp_ns=1_500_000_007)
    assert isinstance(msg.data, np.ndarray)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_007)
    np.testing.assert_array_equal(raw_image_view(msg), raw)
    np.testing.assert_array_equal(image_to_array(msg), expected_rgb(raw, encoding))


def test_mono8_accepts_two_dimensional_array_and_expands_to_rgb():
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4)
    rgb = image_to_array(array_to_image(gray, "mono8"))
    assert rgb.shape == (3, 4, 3)
    for c in range(3):
        np.testing.assert_array_equal(rgb[:, :, c], gray)


def test_rgb8_is_a_zero_copy_read_only_view_unless_copy_requested():
    raw = random_pixels(np.random.default_rng(3), 6, 5, 3)
    msg = array_to_image(raw, "rgb8")
    view = image_to_array(msg)
    assert np.shares_memory(view, np.frombuffer(msg.data, dtype=np.uint8))
    with pytest.raises(ValueError):
        view[0, 0, 0] = 1
    own = image_to_array(msg, copy=True)
    own[0, 0, 0] ^= 0xFF
    assert own[0, 0, 0] != view[0, 0, 0]


@pytest.mark.parametrize("encoding", SUPPORTED_ENCODINGS)
@pytest.mark.parametrize("pad", [1, 3, 13])
def test_row_padding_is_skipped(encoding, pad):
    raw = random_pixels(np.random.default_rng(pad), 4, 5, CHANNELS[encoding])
    msg = padded_message(raw, encoding, pad)
    np.testing.assert_array_equal(raw_image_view(msg), raw)
    rgb = image_to_array(msg)
    np.testing.assert_array_equal(rgb, expected_rgb(raw, encoding))


def test_padded_rclpy_message_with_odd_step():
    raw = random_pixels(np.random.default_rng(4), 3, 3, 3)
    ns = padded_message(raw, "bgr8", pad=5)
    msg = RclpyImage(height=3, width=3, encoding="bgr8", step=ns.step)
    msg.data = ns.data
    np.testing.assert_array_equal(image_to_array(msg), raw[:, :, ::-1])


@settings(max_examples=40, deadline=None)
@given(height=st.integers(1, 6), width=st.integers(1, 6), pad=st.integers(0, 7),
       encoding=st.sampled_from(SUPPORTED_ENCODINGS), seed=st.integers(0, 2**16))
def test_any_geometry_round_trips(height, width, pad, encoding, seed):
    raw = random_pixels(np.random.default_rng(seed), height, width, CHANNELS[encoding])
    np.testing.assert_array_equal(image_to_array(padded_message(raw, encoding, pad)), expected_rgb(raw, encoding))


@pytest.mark.parametrize("encoding", SUPPORTED_ENCODINGS)
def test_big_endian_flag_is_irrelevant_for_8_bit(encoding):
    raw = random_pixels(np.random.default_rng(5), 2, 3, CHANNELS[encoding])
    little = image_to_array(padded_message(raw, encoding, 0, big_endian=0))
    big = image_to_array(padded_message(raw, encoding, 0, big_endian=1))
    np.testing.assert_array_equal(little, big)


@pytest.mark.parametrize("encoding", ["mono16", "16UC1", "rgb16"])
@pytest.mark.parametrize("big_endian", [0, 1])
def test_sixteen_bit_encodings_rejected_clearly(encoding, big_endian):
    msg = SimpleNamespace(height=2, width=2, encoding=encoding, is_bigendian=big_endian, step=4,
                          data=bytes(8))
    with pytest.raises(ImageConversionError, match="16-bit") as info:
        image_to_array(msg)
    for name in SUPPORTED_ENCODINGS:
        assert name in str(info.value)


@pytest.mark.parametrize("encoding", ["bayer_rggb8", "yuv422", "32FC1", "8UC3", "jpeg", ""])
def test_unsupported_encodings_list_the_supported_ones(encoding):
    msg = SimpleNamespace(height=2, width=2, encoding=encoding, is_bigendian=0, step=8, data=bytes(16))
    with pytest.raises(ImageConversionError, match="supported encodings are: rgb8, bgr8, mono8, rgba8, bgra8"):
        image_to_array(msg)


def test_short_data_names_the_fields():
    msg = SimpleNamespace(height=4, width=4, encoding="rgb8", is_bigendian=0, step=12, data=bytes(47))
    with pytest.raises(ImageConversionError, match=r"47 bytes.*height\*step = 4\*12 = 48"):
        image_to_array(msg)


def test_short_last_row_of_padded_image_is_rejected():
    raw = random_pixels(np.random.default_rng(6), 3, 2, 3)
    msg = padded_message(raw, "rgb8", pad=2)
    msg.data = msg.data[:-1]
    with pytest.raises(ImageConversionError, match="truncated"):
        image_to_array(msg)


@pytest.mark.parametrize("height,width", [(0, 4), (4, 0), (0, 0)])
def test_empty_image_is_rejected(height, width):
    msg = RclpyImage(height=height, width=width, encoding="rgb8", step=width * 3)
    with pytest.raises(ImageConversionError, match="must be positive"):
        image_to_array(msg)


def test_step_shorter_than_a_row_is_rejected():
    msg = SimpleNamespace(height=2, width=4, encoding="rgba8", is_bigendian=0, step=15, data=bytes(64))
    with pytest.raises(ImageConversionError, match="step=15"):
        image_to_array(msg)


def test_not_an_image_message():
    with pytest.raises(ImageConversionError, match="without 'height'"):
        image_to_array(SimpleNamespace(width=1))


def test_encoding_case_and_channels():
    assert encoding_channels("BGRA8") == 4
    raw = random_pixels(np.random.default_rng(7), 2, 2, 3)
    msg = padded_message(raw, "RGB8", 0)
    np.testing.assert_array_equal(image_to_array(msg), raw)


def test_array_to_image_rejects_bad_arrays():
    with pytest.raises(ImageConversionError, match="uint8"):
        array_to_image(np.zeros((2, 2, 3), dtype=np.float32), "rgb8")
    with pytest.raises(ImageConversionError, match=r"expected \(H, W, 4\)"):
        array_to_image(np.zeros((2, 2, 3), dtype=np.uint8), "bgra8")
    with pytest.raises(ImageConversionError, match="empty"):
        array_to_image(np.zeros((0, 2, 3), dtype=np.uint8), "rgb8")
    with pytest.raises(ImageConversionError, match="header="):
        array_to_image(np.zeros((2, 2, 3), dtype=np.uint8), "rgb8",
                       msg_type=typestore().types["sensor_msgs/msg/Image"])
    with pytest.raises(ImageConversionError, match="16-bit"):
        array_to_image(np.zeros((2, 2), dtype=np.uint8), "mono16")


def test_array_to_image_keeps_header_and_accepts_non_contiguous_arrays():
    header = RclpyHeader(frame_id="cam_optical_frame")
    header.stamp.sec, header.stamp.nanosec = 12, 34
    raw = random_pixels(np.random.default_rng(8), 4, 6, 3)[:, ::2]
    msg = array_to_image(raw, "rgb8", header=header)
    assert msg.header.frame_id == "cam_optical_frame" and msg.header.stamp.nanosec == 34
    np.testing.assert_array_equal(image_to_array(msg), raw)


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_compressed_round_trip_rclpy_and_rosbags(fmt):
    yy, xx = np.mgrid[0:24, 0:32]
    rgb = np.stack([xx * 8, yy * 10, np.full_like(xx, 40)], axis=2).astype(np.uint8)
    rclpy_msg = compress_image(rgb, RclpyHeader(), fmt=fmt)
    assert isinstance(rclpy_msg, RclpyCompressedImage)
    rosbags_msg = cdr_round_trip(
        compress_image(rgb, make_header(3), msg_type=typestore().types["sensor_msgs/msg/CompressedImage"],
                       fmt=fmt), "sensor_msgs/msg/CompressedImage")
    for msg in (rclpy_msg, rosbags_msg):
        decoded = compressed_image_to_array(msg)
        assert decoded.shape == (24, 32, 3)
        tolerance = 0 if fmt == "png" else 12
        assert np.abs(decoded.astype(int) - rgb).max() <= tolerance
        # channel order: red grows along x, green along y
        assert decoded[0, -1, 0] > decoded[0, 0, 0] + 100 and decoded[-1, 0, 1] > decoded[0, 0, 1] + 100


def test_compressed_image_transport_format_string_and_errors():
    rgb = np.zeros((4, 4, 3), dtype=np.uint8)
    msg = compress_image(rgb, RclpyHeader(), fmt="png")
    msg.format = "rgb8; png compressed bgr8"
    assert compressed_image_to_array(msg).shape == (4, 4, 3)
    depth = SimpleNamespace(format="16UC1; compressedDepth png", data=bytes(msg.data))
    with pytest.raises(ImageConversionError, match="compressedDepth"):
        compressed_image_to_array(depth)
    with pytest.raises(ImageConversionError, match="could not decode"):
        compressed_image_to_array(SimpleNamespace(format="jpeg", data=b"not a jpeg at all"))
    with pytest.raises(ImageConversionError, match="empty"):
        compressed_image_to_array(SimpleNamespace(format="png", data=b""))
    with pytest.raises(ImageConversionError, match="not jpeg or png"):
        compressed_image_to_array(SimpleNamespace(format="tiff", data=b"x"))
