"""sensor_msgs/Image and sensor_msgs/CompressedImage <-> numpy, written for this package (no cv_bridge).

Works on rclpy message objects (``data`` is ``array('B')`` or bytes) and on messages deserialised by rosbags
(``data`` is a numpy uint8 array) alike: only the attributes ``height``, ``width``, ``encoding``, ``step``,
``is_bigendian`` and ``data`` are read.

Arrays are (H, W, C) uint8, rows top to bottom, x = column. The pipeline wants RGB, so ``image_to_array``
always returns (H, W, 3) RGB: mono8 is expanded to three equal channels and alpha is dropped.
``raw_image_view`` gives the pixels in the message's own channel order without conversion.
"""

from __future__ import annotations

import array as _array

import cv2
import numpy as np

from starmap_ros.ros.compressed_format import CompressedFormatError, check_complete, parse_format, read_header

#: encoding -> (channels, index of R, G, B in the pixel; None for mono)
_ENCODINGS = {
    "rgb8": (3, (0, 1, 2)),
    "bgr8": (3, (2, 1, 0)),
    "mono8": (1, None),
    "rgba8": (4, (0, 1, 2)),
    "bgra8": (4, (2, 1, 0)),
}
SUPPORTED_ENCODINGS = tuple(_ENCODINGS)
_TO_RGB = {"bgr8": cv2.COLOR_BGR2RGB, "mono8": cv2.COLOR_GRAY2RGB, "rgba8": cv2.COLOR_RGBA2RGB,
           "bgra8": cv2.COLOR_BGRA2RGB}

_SIXTEEN_BIT = ("mono16", "rgb16", "bgr16", "rgba16", "bgra16", "16uc1", "16uc3", "16sc1")
#: Largest image a CompressedImage header may claim (64 Mi pixels, e.g. 8192 x 8192): checked before decoding,
#: so a hostile header never gets its pixels allocated.
MAX_COMPRESSED_PIXELS = 64 * 1024 * 1024


class ImageConversionError(ValueError):
    """An image message that cannot become an array (or back); the text names the field and the fix.
    ``reason``: a short code for counting; compressed images give "unsupported_format", "empty",
    "truncated", "corrupt", "too_large" or "bit_depth", everything else "invalid"."""

    def __init__(self, message: str, reason: str = "invalid"):
        super().__init__(message)
        self.reason = reason


def encoding_channels(encoding: str) -> int:
    """Channels per pixel of a supported encoding; raises ImageConversionError for any other."""
    return _ENCODINGS[_normalise_encoding(encoding)][0]


def _normalise_encoding(encoding) -> str:
    name = str(encoding).strip().lower()
    if name in _ENCODINGS:
        return name
    supported = ", ".join(SUPPORTED_ENCODINGS)
    if name in _SIXTEEN_BIT:
        raise ImageConversionError(
            f"image encoding '{encoding}' is 16-bit, which is not supported (big- or little-endian); "
            f"publish one of: {supported} (e.g. convert with image_proc or scale to 8 bit upstream)")
    raise ImageConversionError(
        f"unsupported image encoding '{encoding}'; supported encodings are: {supported} "
        "(debayer / convert colour upstream, e.g. with image_proc)")


def as_uint8_buffer(data, field: str, error=None) -> np.ndarray:
    """A message's uint8[] payload (array('B'), bytes or numpy) as a flat uint8 array, zero-copy if possible.

    ``error`` is the exception class raised for a payload that is not bytes (default ImageConversionError).
    """
    error = error or ImageConversionError
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise error(f"{field} must hold uint8 bytes, got dtype {data.dtype}")
        return data.reshape(-1)
    if isinstance(data, (bytes, bytearray, memoryview, _array.array)):
        return np.frombuffer(data, dtype=np.uint8)
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise error(f"{field} must be a byte sequence, got {type(data).__name__}") from exc


def _checked_geometry(msg) -> tuple[int, int, int, int, str]:
    """(height, width, channels, step, encoding) of an Image message, checked against each other."""
    for name in ("height", "width", "encoding", "step", "data"):
        if not hasattr(msg, name):
            raise ImageConversionError(
                f"expected a sensor_msgs/Image, got {type(msg).__name__} without '{name}'")
    encoding = _normalise_encoding(msg.encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    channels = _ENCODINGS[encoding][0]
    if height <= 0 or width <= 0:
        raise ImageConversionError(
            f"image has height={height}, width={width}: both must be positive (an empty image carries no "
            "pixels; check the camera driver)")
    if step < width * channels:
        raise ImageConversionError(
            f"image step={step} is shorter than width*channels={width * channels} for {encoding}: "
            "step is the row length in bytes and must include every pixel of the row")
    return height, width, channels, step, encoding


def raw_image_view(msg) -> np.ndarray:
    """The pixels of a sensor_msgs/Image as a read-only (H, W, C) uint8 view, in the message's channel order.

    No copy is made: row padding (``step`` > width * C) is skipped with strides. ``is_bigendian`` does not
    matter for the supported 8-bit encodings. Raises ImageConversionError for bad geometry, short data or an
    unsupported encoding.
    """
    height, width, channels, step, _ = _checked_geometry(msg)
    flat = as_uint8_buffer(msg.data, "image data")
    needed = height * step
    if flat.size < needed:
        raise ImageConversionError(
            f"image data has {flat.size} bytes, but height*step = {height}*{step} = {needed} are needed: "
            "the message is truncated or its step/height fields are wrong")
    view = np.ndarray(shape=(height, width, channels), dtype=np.uint8, buffer=flat[:needed],
                      strides=(step, channels, 1))
    view.flags.writeable = False
    return view


def image_to_array(msg, copy: bool = False) -> np.ndarray:
    """A sensor_msgs/Image as an (H, W, 3) uint8 RGB array.

    rgb8 comes back as a read-only view of the message data (no copy) unless ``copy``; the other encodings
    are converted into a new C-contiguous array (mono8 expanded to three channels, alpha dropped).
    """
    raw = raw_image_view(msg)
    encoding = _normalise_encoding(msg.encoding)
    if encoding == "rgb8":
        return raw.copy() if copy else raw
    # cv2 reads the strided view directly (row padding included) and writes one contiguous array
    return cv2.cvtColor(raw, _TO_RGB[encoding])


def is_rosbags_type(msg_type) -> bool:
    """True for a rosbags message class or instance, False for rclpy ones."""
    # rosbags' generated message dataclasses carry their ROS type name here; rclpy classes do not.
    return hasattr(msg_type, "__msgtype__")


def message_bytes(payload: np.ndarray, msg_type):
    """Bytes of ``payload`` in the container the message class expects for a uint8[] field."""
    flat = np.ascontiguousarray(payload).reshape(-1).view(np.uint8)
    if is_rosbags_type(msg_type):
        return flat.copy()
    data = _array.array("B")
    data.frombytes(memoryview(flat))
    return data


def build_message(msg_type, data, **fields):
    """``msg_type(**fields)`` with its uint8[] ``data`` (from ``message_bytes``) attached without a copy.

    rclpy's constructors copy a ``data`` keyword into a new array; assigning the array afterwards does not.
    """
    if is_rosbags_type(msg_type):
        return msg_type(**fields, data=data)
    msg = msg_type(**fields)
    msg.data = data
    return msg


def array_to_image(image: np.ndarray, encoding: str, header=None, msg_type=None):
    """A sensor_msgs/Image from an (H, W, C) or (H, W) uint8 array given in ``encoding``'s channel order.

    ``msg_type`` is the Image class to build (default: rclpy's ``sensor_msgs.msg.Image``, imported lazily);
    a rosbags class (``typestore.types['sensor_msgs/msg/Image']``) works too and then needs ``header``.
    The result has no row padding (step = W * C) and is_bigendian = 0.
    """
    name = _normalise_encoding(encoding)
    channels = _ENCODINGS[name][0]
    arr = np.asarray(image)
    if arr.dtype != np.uint8:
        raise ImageConversionError(f"image array must be uint8 for {name}, got {arr.dtype}")
    if arr.ndim == 2 and channels == 1:
        arr = arr[:, :, None]
    if arr.ndim != 3 or arr.shape[2] != channels:
        raise ImageConversionError(
            f"image array of shape {arr.shape} does not fit {name}: expected (H, W, {channels})"
            + (" or (H, W)" if channels == 1 else ""))
    height, width = arr.shape[:2]
    if height == 0 or width == 0:
        raise ImageConversionError(f"image array of shape {arr.shape} is empty: height and width must be > 0")
    if msg_type is None:
        from sensor_msgs.msg import Image as msg_type
    if header is None:
        if is_rosbags_type(msg_type):
            raise ImageConversionError("a rosbags Image class needs header= built from the same typestore")
        from std_msgs.msg import Header
        header = Header()
    return build_message(msg_type, message_bytes(arr, msg_type), header=header, height=height, width=width,
                         encoding=name, is_bigendian=0, step=width * channels)


def compressed_image_to_array(msg, max_pixels: int = MAX_COMPRESSED_PIXELS) -> np.ndarray:
    """A sensor_msgs/CompressedImage (JPEG or PNG) as an (H, W, 3) uint8 RGB array.

    ``format`` may be plain ("jpeg", "png", "" = decided by the data) or image_transport's "<encoding>; jpeg
    compressed <encoding>" form (``compressed_format.parse_format``). Before anything is decoded the JPEG
    frame header or PNG IHDR is read: a header that claims more than ``max_pixels`` pixels, more than 8 bits
    per sample, or data that is truncated or corrupt raises ImageConversionError, as do compressedDepth, an
    unknown format and empty data. Grey images come back as three equal channels; alpha is dropped.
    """
    try:
        fmt = parse_format(getattr(msg, "format", ""))
        flat = as_uint8_buffer(msg.data, "compressed image data")
        if flat.size == 0:
            raise CompressedFormatError(f"CompressedImage data is empty (format '{fmt.text}'): the publisher "
                                        "sent no image; check the camera driver or the recording", "empty")
        data = flat.tobytes()
        header = read_header(data)
        if header.pixels > int(max_pixels):
            raise CompressedFormatError(
                f"CompressedImage {header.codec} header claims {header.width} x {header.height} = "
                f"{header.pixels} pixels, more than the limit of {int(max_pixels)}: not decoded (a corrupt or "
                "hostile header; send smaller images, or raise max_pixels)", "too_large")
        if header.bit_depth > 8:
            raise CompressedFormatError(
                f"CompressedImage {header.codec} has {header.bit_depth} bits per sample, which is not "
                "supported (8-bit colour or grey only, as for raw images): compress 8-bit images", "bit_depth")
        check_complete(data, header)
    except CompressedFormatError as exc:
        raise ImageConversionError(str(exc), exc.reason) from exc
    # EXIF orientation is ignored, as image_transport's subscriber does: pixels stay in the sensor's layout,
    # which camera_info describes
    bgr = cv2.imdecode(flat, cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if bgr is None or bgr.shape[:2] != (header.height, header.width):
        raise ImageConversionError(
            f"could not decode {flat.size} bytes of {header.codec} data ({header.width} x {header.height}, "
            f"format '{fmt.text}'): the compressed data is corrupt", "corrupt")
    return np.ascontiguousarray(bgr if fmt.rgb_order else bgr[:, :, ::-1])


def compress_image(image: np.ndarray, header, msg_type=None, fmt: str = "jpeg", quality: int = 95,
                   format_string: str | None = None):
    """Encode an (H, W, 3) RGB uint8 array as a sensor_msgs/CompressedImage (for test bags and tools).

    The file holds BGR, as image_transport writes it; ``format`` is ``fmt`` unless ``format_string`` is
    given (e.g. image_transport's "rgb8; jpeg compressed bgr8").
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim != 3 or arr.shape[2] != 3:
        raise ImageConversionError(f"compress_image needs an (H, W, 3) uint8 RGB array, got {arr.shape} "
                                   f"{arr.dtype}")
    if fmt not in ("jpeg", "png"):
        raise ImageConversionError(f"compressed format must be 'jpeg' or 'png', got '{fmt}'")
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if fmt == "jpeg" else []
    ok, encoded = cv2.imencode("." + ("jpg" if fmt == "jpeg" else "png"), arr[:, :, ::-1], params)
    if not ok:
        raise ImageConversionError(f"OpenCV could not encode a {arr.shape} image as {fmt}")
    if msg_type is None:
        from sensor_msgs.msg import CompressedImage as msg_type
    return build_message(msg_type, message_bytes(encoded, msg_type), header=header,
                         format=fmt if format_string is None else format_string)
