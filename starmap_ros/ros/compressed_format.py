"""What a sensor_msgs/CompressedImage says it holds: its ``format`` string and its JPEG / PNG header.

Read before decoding, so that a bad message gets a named error and a hostile header never gets its pixels
allocated. Pure Python on bytes (no OpenCV); ``image_codec.compressed_image_to_array`` decodes.

``format`` strings understood (case and surrounding spaces ignored):

- a plain codec, as older image_transport versions and many tools write it: "jpeg", "jpg", "png";
- "" (no format): the data's magic bytes decide;
- image_transport's compressed plugin: "<encoding>; <jpeg|png> compressed <compressed encoding>", e.g.
  "rgb8; jpeg compressed bgr8", "bgr8; png compressed bgr8", "mono8; jpeg compressed mono8" (some versions
  leave the compressed encoding out: "mono8; jpeg compressed "). The compressed encoding says the channel
  order of the file: "bgr8" (what image_transport writes for colour) is OpenCV's order; "rgb8" means the
  publisher compressed RGB pixels as they were, so OpenCV's decoded "BGR" array is RGB already.

"compressedDepth" (16-bit depth) and any other codec are refused. The bytes decide JPEG vs PNG when the
format names the other one (OpenCV decodes either), so a mislabelled but valid image still decodes.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

JPEG_MAGIC = b"\xff\xd8"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CODECS = {"jpeg": "jpeg", "jpg": "jpeg", "png": "png"}
_TRANSPORT_FORMAT = re.compile(r"^(?P<encoding>[^;]*);\s*(?P<codec>\S+)\s+compressed(?:\s+(?P<target>\S+))?$")
# JPEG start-of-frame markers (baseline, extended, progressive, lossless; Huffman and arithmetic coding)
_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
_STANDALONE_MARKERS = frozenset({0x01, *range(0xD0, 0xD8)})  # TEM, RST0-7: no length field
_SOS, _EOI = 0xDA, 0xD9


class CompressedFormatError(ValueError):
    """A CompressedImage whose format string or header cannot be used; the text names the problem and fix.
    ``reason``: a short code for counting ("unsupported_format", "truncated", "corrupt", ...)."""

    def __init__(self, message: str, reason: str = "corrupt"):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class CompressedFormat:
    """A parsed ``format``: codec "jpeg", "png" or "" (not stated), the original ``encoding`` ("" when not
    stated) and the ``compressed_encoding`` of the file ("" when not stated)."""

    text: str
    codec: str
    encoding: str = ""
    compressed_encoding: str = ""

    @property
    def rgb_order(self) -> bool:
        """True when the file holds RGB in OpenCV's BGR slots (compressed encoding rgb8 / rgba8)."""
        return self.compressed_encoding.startswith("rgb")


@dataclass(frozen=True)
class ImageHeader:
    """What the data's own header claims: codec, width and height in pixels, bits per sample."""

    codec: str
    width: int
    height: int
    bit_depth: int
    data_offset: int = 0  # where the image data starts: after the JPEG SOS marker, after the PNG IHDR

    @property
    def pixels(self) -> int:
        return self.width * self.height


def parse_format(text) -> CompressedFormat:
    """Parse a CompressedImage ``format`` (module doc); raises CompressedFormatError for compressedDepth and
    for anything that is not JPEG or PNG."""
    raw = "" if text is None else str(text)
    name = raw.strip().lower()
    if "compresseddepth" in name:
        raise CompressedFormatError(
            f"CompressedImage format '{raw}' is compressedDepth (16-bit depth), which is not supported; "
            "record or subscribe to the colour image's compressed topic instead", reason="unsupported_format")
    if name in ("", *CODECS):
        return CompressedFormat(raw, CODECS.get(name, ""))
    match = _TRANSPORT_FORMAT.match(name)
    if match and match["codec"] in CODECS:
        return CompressedFormat(raw, CODECS[match["codec"]], match["encoding"].strip(), match["target"] or "")
    raise CompressedFormatError(
        f"CompressedImage format '{raw}' is not jpeg or png: expected 'jpeg', 'png' or image_transport's "
        "'<encoding>; jpeg compressed <encoding>' / '<encoding>; png compressed <encoding>' (publish with "
        "image_transport's compressed plugin, or send a raw sensor_msgs/Image)", reason="unsupported_format")


def read_header(data: bytes) -> ImageHeader:
    """The JPEG (SOF segment) or PNG (IHDR chunk) header of compressed image bytes, checked for truncation
    and corruption of the headers (the image data is checked by ``check_complete``); raises
    CompressedFormatError naming what is wrong."""
    if data.startswith(PNG_MAGIC):
        return _png_header(data)
    if data.startswith(JPEG_MAGIC):
        return _jpeg_header(data)
    raise CompressedFormatError(
        f"compressed image data ({len(data)} bytes) is neither JPEG (starts FF D8) nor PNG (starts 89 50 4E 47);"
        f" it starts {data[:8].hex(' ').upper()}: the publisher sends another codec or corrupt data")


def _png_header(data: bytes) -> ImageHeader:
    # signature (8), IHDR length (4) and type (4), IHDR data (13: width, height, depth, colour, ...), CRC (4)
    if len(data) < 33:
        raise CompressedFormatError(f"PNG data is truncated: {len(data)} bytes end inside its IHDR header "
                                    "(33 bytes needed): the message was cut off", reason="truncated")
    length, chunk = int.from_bytes(data[8:12], "big"), data[12:16]
    if chunk != b"IHDR" or length != 13:
        raise CompressedFormatError(f"PNG data is corrupt: its first chunk is {chunk!r} of {length} bytes, "
                                    "not the 13-byte IHDR header")
    if zlib.crc32(data[12:29]) != int.from_bytes(data[29:33], "big"):
        raise CompressedFormatError("PNG data is corrupt: the IHDR header's CRC does not match its contents")
    width, height = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if width == 0 or height == 0:
        raise CompressedFormatError(f"PNG header claims {width} x {height} pixels: both must be > 0")
    return ImageHeader("png", width, height, int(data[24]), 33)


def _jpeg_header(data: bytes) -> ImageHeader:
    """Walk the JPEG segments up to the first scan (SOS); the frame header (SOF) must come before it."""
    frame, pos, n = None, 2, len(data)  # frame: (width, height, sample precision) from the SOF
    truncated = CompressedFormatError(f"JPEG data is truncated: {n} bytes end inside its headers, before the "
                                      "image data: the message was cut off", reason="truncated")
    while True:
        if pos >= n:
            raise truncated
        if data[pos] != 0xFF:
            raise CompressedFormatError(f"JPEG data is corrupt: expected a segment marker (FF) at byte {pos}, "
                                        f"found {data[pos]:02X}")
        while pos < n and data[pos] == 0xFF:  # FF fill bytes may precede a marker
            pos += 1
        if pos >= n:
            raise truncated
        marker, pos = data[pos], pos + 1
        if marker in _STANDALONE_MARKERS:
            continue
        if marker == _SOS:
            break
        if marker in (_EOI, 0xD8, 0x00):
            raise CompressedFormatError(f"JPEG data is corrupt: marker FF {marker:02X} at byte {pos - 2} before "
                                        "any image data")
        if pos + 2 > n:
            raise truncated
        length = int.from_bytes(data[pos:pos + 2], "big")
        if length < 2:
            raise CompressedFormatError(f"JPEG data is corrupt: segment FF {marker:02X} has length {length}")
        if marker in _SOF_MARKERS and frame is None:
            if pos + 7 > n:
                raise truncated
            # length (2), sample precision (1), height (2), width (2)
            height, width = (int.from_bytes(data[i:i + 2], "big") for i in (pos + 3, pos + 5))
            frame = (width, height, int(data[pos + 2]))
        pos += length
    if frame is None:
        raise CompressedFormatError("JPEG data is corrupt: its image data starts without a frame header (SOF)")
    if frame[0] == 0 or frame[1] == 0:
        raise CompressedFormatError(f"JPEG header claims {frame[0]} x {frame[1]} pixels: both must be > 0 (a "
                                    "height defined later by a DNL marker is not supported)")
    return ImageHeader("jpeg", *frame, pos)


def check_complete(data: bytes, header: ImageHeader) -> None:
    """Raise CompressedFormatError when the data ends before its end marker (JPEG EOI after the scan, PNG
    IEND chunk): the message was cut off. Entropy-coded JPEG data escapes FF bytes, so FF D9 after the scan
    start is the real end marker."""
    end = b"\xff\xd9" if header.codec == "jpeg" else b"IEND"
    if data.rfind(end, header.data_offset) < 0:
        name = "end-of-image marker (FF D9)" if header.codec == "jpeg" else "IEND chunk"
        raise CompressedFormatError(f"{header.codec.upper()} data is truncated: {len(data)} bytes end without "
                                    f"the {name} after the image data: the message was cut off", reason="truncated")
