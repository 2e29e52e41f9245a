"""sensor_msgs/Image and CompressedImage <-> numpy on rclpy and rosbags messages."""

from __future__ import annotations

import re
import struct
import zlib
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sensor_msgs.msg import CompressedImage as RclpyCompressedImage
from sensor_msgs.msg import Image as RclpyImage
from std_msgs.msg import Header as RclpyHeader

from starmap_ros.ros import image_codec
from starmap_ros.ros.compressed_format import CompressedFormat, parse_format
from starmap_ros.ros.image_codec import (
    MAX_COMPRESSED_PIXELS,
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


def gradient_rgb(height: int = 24, width: int = 32) -> np.ndarray:
    """Red grows along x, green along y, blue constant: every channel tells where it came from."""
    yy, xx = np.mgrid[0:height, 0:width]
    return np.stack([xx * 8, yy * 10, np.full_like(xx, 40)], axis=2).astype(np.uint8)


def encoded(pixels: np.ndarray, ext: str) -> bytes:
    return cv2.imencode(ext, pixels)[1].tobytes()


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return struct.pack(">I", len(payload)) + kind + payload + struct.pack(">I", zlib.crc32(kind + payload))


def png_bomb(width: int = 100_000, height: int = 100_000) -> bytes:
    """A PNG whose IHDR claims width x height 8-bit RGB pixels, with a tiny IDAT and IEND (valid CRCs)."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + png_chunk(b"IHDR", ihdr) + png_chunk(b"IDAT", zlib.compress(b"\x00" * 64))
            + png_chunk(b"IEND", b""))


def jpeg_bomb(width: int = 60_000, height: int = 60_000) -> bytes:
    """SOI, a baseline SOF claiming width x height (3 components), a minimal SOS, a little data and EOI."""
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 17, 8, height, width, 3) + b"\x01\x22\x00\x02\x11\x01\x03\x11\x01"
    sos = b"\xff\xda" + struct.pack(">HB", 12, 3) + b"\x01\x00\x02\x11\x03\x11\x00\x3f\x00"
    return b"\xff\xd8" + sof + sos + b"\x12\x34" * 8 + b"\xff\xd9"


@pytest.mark.parametrize("fmt,ext,swap", [
    ("jpeg", ".jpg", True), ("JPG", ".jpg", True), ("png", ".png", True), ("", ".png", True), ("", ".jpg", True),
    ("rgb8; jpeg compressed bgr8", ".jpg", True), ("bgr8; png compressed bgr8", ".png", True),
    ("bgra8; png compressed bgra8", ".png", True),
    # a publisher that compressed RGB pixels as they were says so; the file then holds RGB in BGR's slots
    ("rgb8; png compressed rgb8", ".png", False),
])
def test_image_transport_format_strings_decode_to_rgb(fmt, ext, swap):
    rgb = gradient_rgb()
    data = encoded(np.ascontiguousarray(rgb[:, :, ::-1]) if swap else rgb, ext)
    decoded = compressed_image_to_array(SimpleNamespace(format=fmt, data=data))
    assert decoded.shape == (24, 32, 3) and decoded.dtype == np.uint8
    assert np.abs(decoded.astype(int) - rgb).max() <= (0 if ext == ".png" else 12)


@pytest.mark.parametrize("fmt,ext", [("mono8; jpeg compressed mono8", ".jpg"), ("mono8; jpeg compressed ", ".jpg"),
                                     ("mono8; png compressed mono8", ".png")])
def test_mono_compressed_images_become_three_equal_channels(fmt, ext):
    grey = gradient_rgb()[:, :, 0]
    decoded = compressed_image_to_array(SimpleNamespace(format=fmt, data=encoded(grey, ext)))
    assert decoded.shape == (24, 32, 3)
    assert (decoded[:, :, 0] == decoded[:, :, 1]).all() and (decoded[:, :, 1] == decoded[:, :, 2]).all()
    assert np.abs(decoded[:, :, 0].astype(int) - grey).max() <= (0 if ext == ".png" else 12)


def test_format_parsing():
    assert parse_format("rgb8; jpeg compressed bgr8") == CompressedFormat("rgb8; jpeg compressed bgr8", "jpeg",
                                                                         "rgb8", "bgr8")
    assert parse_format(" PNG ").codec == "png" and parse_format(None).codec == ""
    assert parse_format("mono8; jpeg compressed ").compressed_encoding == ""
    assert parse_format("rgb8; png compressed rgb8").rgb_order and not parse_format("png").rgb_order


def test_compress_image_writes_the_image_transport_format_string():
    msg = compress_image(gradient_rgb(), RclpyHeader(), fmt="jpeg", format_string="rgb8; jpeg compressed bgr8")
    assert msg.format == "rgb8; jpeg compressed bgr8"
    assert np.abs(compressed_image_to_array(msg).astype(int) - gradient_rgb()).max() <= 12


def never_decode(monkeypatch):
    """Make OpenCV's decoder fail the test: the checks must refuse these inputs before decoding."""
    def refuse(*args, **kwargs):
        raise AssertionError("cv2.imdecode was called")
    monkeypatch.setattr(image_codec.cv2, "imdecode", refuse)


@pytest.mark.parametrize("data,claim", [(png_bomb(), "png header claims 100000 x 100000 = 10000000000 pixels"),
                                        (jpeg_bomb(), "jpeg header claims 60000 x 60000 = 3600000000 pixels")])
def test_decompression_bomb_headers_are_refused_before_decoding(monkeypatch, data, claim):
    never_decode(monkeypatch)
    with pytest.raises(ImageConversionError, match=f"{claim}, more than the limit of {MAX_COMPRESSED_PIXELS}"
                       ) as error:
        compressed_image_to_array(SimpleNamespace(format="png", data=data))
    assert error.value.reason == "too_large"


def test_max_pixels_limit_is_a_parameter(monkeypatch):
    msg = SimpleNamespace(format="png", data=encoded(gradient_rgb(10, 20), ".png"))
    assert compressed_image_to_array(msg, max_pixels=200).shape == (10, 20, 3)
    never_decode(monkeypatch)
    with pytest.raises(ImageConversionError, match="10 = 200 pixels, more than the limit of 199"):
        compressed_image_to_array(msg, max_pixels=199)


def bad_jpegs() -> dict[str, tuple[bytes, str]]:
    jpeg = encoded(gradient_rgb(), ".jpg")
    noisy = encoded(random_pixels(np.random.default_rng(3), 64, 64, 3), ".jpg")  # mostly scan data
    dht = jpeg.find(b"\xff\xc4")
    bogus_tables = jpeg[:dht + 5] + b"\xff" * 16 + jpeg[dht + 21:]  # impossible Huffman code counts
    return {
        "truncated_half": (noisy[: len(noisy) // 2], "JPEG data is truncated: .* end without the end-of-image"),
        "truncated_in_headers": (jpeg[:100], "JPEG data is truncated: 100 bytes end inside its headers"),
        "just_soi": (b"\xff\xd8", "JPEG data is truncated"),
        "no_marker_after_soi": (b"\xff\xd8\x00\x10JFIF\x00", "corrupt: expected a segment marker .* at byte 2"),
        "scan_without_frame_header": (b"\xff\xd8\xff\xda\x00\x08\x01\x01\x00\x00\x3f\x00\x12\xff\xd9",
                                      "starts without a frame header"),
        "zero_length_segment": (b"\xff\xd8\xff\xe0\x00\x00", "segment FF E0 has length 0"),
        "zero_height": (jpeg_bomb(32, 0), "claims 32 x 0 pixels"),
        "bogus_huffman_tables": (bogus_tables, "could not decode .* jpeg data \\(32 x 24.*corrupt"),
        "twelve_bit": (jpeg_bomb(8, 8).replace(b"\xff\xc0\x00\x11\x08", b"\xff\xc1\x00\x11\x0c"),
                       "12 bits per sample"),
    }


def expected_reason(case: str) -> str:
    return "truncated" if "truncated" in case or case == "just_soi" else \
        {"twelve_bit": "bit_depth", "sixteen_bit": "bit_depth"}.get(case, "corrupt")


@pytest.mark.parametrize("case", sorted(bad_jpegs()))
def test_corrupt_or_truncated_jpeg_is_named(case):
    data, message = bad_jpegs()[case]
    with pytest.raises(ImageConversionError, match=message) as error:
        compressed_image_to_array(SimpleNamespace(format="rgb8; jpeg compressed bgr8", data=data))
    assert error.value.reason == expected_reason(case)


def test_corrupt_or_truncated_png_is_named():
    png = encoded(gradient_rgb(), ".png")
    cases = {
        "truncated": (png[:-20], "PNG data is truncated: .* without the IEND chunk"),
        "truncated_in_header": (png[:20], "PNG data is truncated: 20 bytes end inside its IHDR"),
        "bad_ihdr_crc": (png[:23] + b"\x99" + png[24:], "IHDR header's CRC does not match"),  # height 24 -> 153
        "not_ihdr_first": (png[:12] + b"IDAT" + png[16:], "first chunk is b'IDAT'"),
        "zero_width": (png_bomb(0, 10), "claims 0 x 10 pixels"),
        "corrupt_pixel_data": (png[:40] + bytes(64) + png[104:], "could not decode .* png data"),
        "sixteen_bit": (encoded(np.zeros((4, 4), np.uint16), ".png"), "16 bits per sample"),
    }
    for case, (data, message) in cases.items():
        with pytest.raises(ImageConversionError, match=message) as error:
            compressed_image_to_array(SimpleNamespace(format="png", data=data))
        assert error.value.reason == expected_reason(case), case


@pytest.mark.parametrize("fmt", ["tiff", "rgb8; tiff compressed bgr8", "h264", "jpeg xl", "jpeg; compressed",
                                 "theora"])
def test_unknown_format_string_is_named(monkeypatch, fmt):
    never_decode(monkeypatch)
    with pytest.raises(ImageConversionError, match=f"format '{re.escape(fmt)}' is not jpeg or png: expected"
                       ) as error:
        compressed_image_to_array(SimpleNamespace(format=fmt, data=encoded(gradient_rgb(), ".png")))
    assert error.value.reason == "unsupported_format"


def test_compressed_depth_empty_data_and_other_codecs_are_named():
    png = encoded(gradient_rgb(), ".png")
    with pytest.raises(ImageConversionError, match="compressedDepth"):
        compressed_image_to_array(SimpleNamespace(format="16UC1; compressedDepth png", data=png))
    for data in (b"", np.zeros(0, np.uint8)):
        with pytest.raises(ImageConversionError, match="CompressedImage data is empty .*format 'png'") as error:
            compressed_image_to_array(SimpleNamespace(format="png", data=data))
        assert error.value.reason == "empty"
    with pytest.raises(ImageConversionError, match="neither JPEG .* nor PNG .* it starts 6E 6F 74 20"):
        compressed_image_to_array(SimpleNamespace(format="jpeg", data=b"not a jpeg at all"))
    # a mislabelled but valid image decodes: the bytes decide the codec
    assert compressed_image_to_array(SimpleNamespace(format="jpeg", data=png)).shape == (24, 32, 3)
