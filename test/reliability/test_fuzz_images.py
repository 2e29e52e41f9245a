"""Fuzzing the image conversions: sensor_msgs/Image, numpy -> Image, CompressedImage (see fuzz_support)."""

from __future__ import annotations

import sys
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import strategies as st

from starmap_ros.ros.image_codec import (
    SUPPORTED_ENCODINGS,
    ImageConversionError,
    array_to_image,
    compressed_image_to_array,
    image_to_array,
    raw_image_view,
)
from test.reliability.fuzz_support import _always, fuzz_pair, payload

# --- sensor_msgs/Image --------------------------------------------------------------------------------------
ENCODINGS = st.one_of(
    st.sampled_from(
        SUPPORTED_ENCODINGS + ("mono16", "rgb16", "16UC1", "yuv422", "bayer_rggb8", "RGB8", " bgr8 ", "")
    ),
    st.text(max_size=8),
)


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
        data=payload(draw, size),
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


@pytest.mark.parametrize("name, replacement, prop, error", [
    ("image_to_array", _always(ImageConversionError), test_image_message_fuzz, ImageConversionError),
    ("array_to_image", _always(ImageConversionError), test_array_to_image_fuzz, AssertionError),
    ("compressed_image_to_array", _always(ImageConversionError), test_compressed_fuzz, ImageConversionError),
])
def test_fuzz_fails_when_a_converter_always_raises(monkeypatch, name, replacement, prop, error):
    monkeypatch.setattr(sys.modules[__name__], name, replacement)
    with pytest.raises(error):
        prop()


def test_fuzz_fails_when_too_few_inputs_convert(monkeypatch):
    """The share check alone: arbitrary inputs only (no valid branch), which mostly do not convert."""
    ci, _ = fuzz_pair(_with_nothing_expected(image_messages()), check_image_message, 0.25)
    with pytest.raises(AssertionError, match="generated inputs converted"):
        ci()
