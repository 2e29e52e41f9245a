"""Frames of a bag as the node would see them: input topics, the node's input gate, per-frame accounting.

Pairing, through the node's own ``InputGate`` (stamp checks; ``runtime.input_gate``), in one of two modes:
- offline (default): every detections message of the bag is indexed first (``StampIndexPairing``), then each
  image is paired with the detections message of exactly its stamp, else the nearest within ``sync_slop``,
  whatever the log order (a slow detector, messages written out of log-time order);
- ``live_sync`` (``--live-sync``): messages in bag (log-time) order through the node's synchroniser
  (``sync_slop`` / ``sync_queue_size``, jump reset), so a bag replayed offline is paired exactly as the node
  would pair it live when messages arrive in recorded order (a late detections message is dropped as stale).
The gate's clock is each message's bag receive time. Camera: ``ros.camera.CameraSource``, the node's code,
with the bag's CameraInfo (latest before each image in log order) and ``assumed_hfov_deg``; a CameraInfo that
cannot be used is counted in ``accounting.camera`` (``camera_info_fallback_<reason>``) and the frame gets the
affine crop. Every image message ends up in ``FrameAccounting``: yielded as a ``Frame`` (the
caller then counts it processed, or skipped for ``no_detections`` / ``decode_error:*``) or skipped here,
with the reason counted:
- ``bad_image:<what>``: not deserialisable, or an encoding / geometry the node rejects;
- ``bad_detections:<what>``: its paired detections could not be read as boxes;
- the gate's image drops, named as the node's /diagnostics names them (``input_gate.IMAGE_DROP_REASONS``):
  ``image_zero_stamp``, ``image_future_stamp`` (more than MAX_FUTURE_STAMP_S ahead of its receive time),
  ``sync_image_stale`` (at or before an already paired stamp: stamps that run backwards),
  ``sync_image_reset`` (queued when the stamps jumped back and the pairing restarted),
  ``sync_image_overflow`` and ``sync_image_unmatched`` (no detection set matched it in time);
- ``sync_image_pending``: still waiting for detections when the bag ended.
``accounting.gate`` holds all the gate's counts (detection sets too, and ``stamp_jumps``); the first jump's
warning is in ``examples["stamp_jump"]``. Images may be sensor_msgs/Image or sensor_msgs/CompressedImage
(jpeg/png); detections vision_msgs Detection2DArray or a box-table PointCloud2; ``detections_type: none`` (or
``--detections-topic none``) treats each whole image as one object.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.storage import BagError
from starmap_ros.bag.topics import DETECTION_ARRAY_TYPE, IMAGE_TYPES, select_detections_topic
from starmap_ros.core.boxes import Boxes
from starmap_ros.core.intrinsics import PinholeIntrinsics
from starmap_ros.ros.camera import FALLBACK_PREFIX, CameraSource
from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.image_codec import ImageConversionError, compressed_image_to_array, image_to_array
from starmap_ros.ros.result_messages import PinholeCamera
from starmap_ros.runtime.input_gate import IMAGE_DROP_REASONS, InputGate, jump_message, stamp_to_ns

CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
COMPRESSED_IMAGE_TYPE = "sensor_msgs/msg/CompressedImage"
GATE_CLOCK = "the bag's receive time"
PENDING_AT_END = "sync_image_pending"


@dataclass(frozen=True)
class Inputs:
    """The topics read: image (Image or CompressedImage), detections (None = whole-image mode) and its kind
    ("vision_msgs", "box_table" or "none"), and camera_info (None = the assumed pinhole)."""

    image_topic: str
    image_type: str
    detections_topic: str | None
    detections_kind: str
    camera_info_topic: str | None = None

    def topics(self) -> list[str]:
        return [t for t in (self.image_topic, self.detections_topic, self.camera_info_topic) if t]


def choose_inputs(reader: BagReader, settings, image_topic: str | None = None,
                  detections_topic: str | None = None, camera_info_topic: str | None = None) -> Inputs:
    """Pick the input topics (flags first, else by type). ``detections_topic`` "none", or the parameter
    ``detections_type: none``, selects whole-image mode; otherwise the topic's type decides its kind."""
    image = reader.select_topic(image_topic, IMAGE_TYPES, "image", "--image-topic")
    whole_image = detections_topic == "none" or (detections_topic is None
                                                  and settings.detections_type == "none")
    detections = None if whole_image else select_detections_topic(reader, detections_topic)
    kind = "none" if detections is None else (
        "vision_msgs" if reader.topics[detections].msgtype == DETECTION_ARRAY_TYPE else "box_table")
    camera_info = None
    if settings.use_camera_info or camera_info_topic:
        camera_info = reader.select_topic(camera_info_topic, (CAMERA_INFO_TYPE,), "camera info",
                                          "--camera-info-topic")
    return Inputs(image, reader.topics[image].msgtype, detections, kind, camera_info)


@dataclass(frozen=True)
class Frame:
    """One paired image. index: position of the image in the bag's image topic; stamp_ns: its header stamp;
    log_time_ns: its bag time; header: its (rosbags) header; image: RGB uint8 (H, W, 3); boxes: Boxes, or
    None in whole-image mode; camera: the intrinsics for pose positions; intrinsics: those for perspective
    crops (None = affine crop; ``StarMapPipeline.process(..., intrinsics=frame.intrinsics)``)."""

    index: int
    stamp_ns: int
    log_time_ns: int
    header: object
    image: np.ndarray
    boxes: Boxes | None
    camera: PinholeCamera
    intrinsics: PinholeIntrinsics | None = None


@dataclass
class FrameAccounting:
    """Where every image message went. ``skipped`` counts by reason; ``examples`` keeps the first message
    of each reason; ``gate`` the input gate's counts (``InputGate.counts``); ``read_error`` a storage error
    that ended reading."""

    images: int = 0
    processed: int = 0
    skipped: Counter = field(default_factory=Counter)
    examples: dict = field(default_factory=dict)
    detection_messages: int = 0
    bad_detection_messages: int = 0
    camera_info_messages: int = 0
    camera: Counter = field(default_factory=Counter)
    gate: dict = field(default_factory=dict)
    read_error: str | None = None

    def skip(self, reason: str, detail: str | None = None) -> None:
        self.skipped[reason] += 1
        if detail and reason not in self.examples:
            self.examples[reason] = detail

    @property
    def accounted(self) -> bool:
        """True when processed + skipped equals the image messages read."""
        return self.processed + sum(self.skipped.values()) == self.images

    def as_dict(self) -> dict:
        return {"images": self.images, "processed": self.processed,
                "skipped": dict(sorted(self.skipped.items())), "accounted": self.accounted,
                "examples": self.examples, "detection_messages": self.detection_messages,
                "bad_detection_messages": self.bad_detection_messages,
                "camera_info_messages": self.camera_info_messages, "camera": dict(sorted(self.camera.items())),
                "gate": self.gate,
                "read_error": self.read_error}


def _image_array(message, msgtype: str) -> np.ndarray:
    if msgtype == COMPRESSED_IMAGE_TYPE:
        return compressed_image_to_array(message)
    return image_to_array(message)


def _bad_image_reason(error: Exception, message) -> str:
    text = str(error)
    if "encoding" in text:
        return f"bad_image:encoding_{str(getattr(message, 'encoding', '?')).strip() or 'empty'}"
    if "truncated" in text or "bytes" in text:
        return "bad_image:short_data"
    if "decode" in text:
        return "bad_image:undecodable"
    return "bad_image:geometry"


class _Pairing:
    """The node's input gate over bag messages, turning its pairs into Frames (or counted skips)."""

    def __init__(self, inputs: Inputs, settings, accounting: FrameAccounting, live_sync: bool = False):
        self.inputs = inputs
        self.accounting = accounting
        if inputs.detections_kind == "none":
            self.gate = InputGate(None, clock_name=GATE_CLOCK)
        elif live_sync:
            self.gate = InputGate.by_stamp(settings.sync_slop, settings.sync_queue_size, clock_name=GATE_CLOCK)
        else:
            self.gate = InputGate.by_stamp_index(settings.sync_slop, clock_name=GATE_CLOCK)
        self.boxes_from = boxes_from_detection2d_array if inputs.detections_kind == "vision_msgs" \
            else boxes_from_box_table
        self.cameras = CameraSource(inputs.camera_info_topic is not None, settings.assumed_hfov_deg)

    def _ready(self, admission, what: str) -> list:
        """Note examples of what the gate dropped or restarted (it counts them), return its pairs."""
        if admission.dropped is not None:
            detail = admission.advice or "its stamp is at or before an already paired stamp"
            self.accounting.examples.setdefault(admission.dropped, f"{what}: {detail}")
        if admission.jump_s is not None:
            self.accounting.examples.setdefault("stamp_jump", f"at {what}: {jump_message(admission.jump_s)}")
        return [(i, m, d) for (i, m), d, _ in admission.pairs]

    def on_image(self, index: int, message) -> list:
        stamp = stamp_to_ns(message.msg.header.stamp)
        return self._ready(self.gate.add_image(stamp, message.log_time_ns, (index, message)),
                           f"image {index} (stamp {stamp} ns)")

    def on_detections(self, message) -> list:
        self.accounting.detection_messages += 1
        if message.msg is None:
            self.accounting.bad_detection_messages += 1
            return []
        stamp = stamp_to_ns(message.msg.header.stamp)
        return self._ready(self.gate.add_detections(stamp, message.log_time_ns, message),
                           f"detections stamped {stamp} ns")

    def on_camera_info(self, message) -> None:
        self.accounting.camera_info_messages += 1
        if message.msg is not None:
            self.cameras.update(message.msg)

    def frame(self, index: int, message, detections) -> Frame | None:
        try:
            image = _image_array(message.msg, self.inputs.image_type)
        except (ImageConversionError, ValueError) as error:
            compressed = self.inputs.image_type == COMPRESSED_IMAGE_TYPE and getattr(error, "reason", None)
            reason = f"bad_image:compressed_{error.reason}" if compressed else _bad_image_reason(error, message.msg)
            self.accounting.skip(reason, f"image {index}: {error}")
            return None
        boxes = None
        if detections is not None:
            try:
                boxes = self.boxes_from(detections.msg)
            except ValueError as error:
                self.accounting.skip(f"bad_detections:{type(error).__name__}", f"image {index}: {error}")
                return None
        choice = self.cameras.for_image(image.shape)
        if choice.fallback is not None:
            key = FALLBACK_PREFIX + choice.fallback
            self.accounting.camera[key] += 1
            self.accounting.examples.setdefault(key, f"image {index}: {choice.error}")
        self.accounting.camera["perspective" if choice.perspective else "affine"] += 1
        return Frame(index, stamp_to_ns(message.msg.header.stamp), message.log_time_ns, message.msg.header,
                     image, boxes, choice.camera, choice.intrinsics)

    def finish(self) -> None:
        """Count the gate's image drops, and the images still waiting for detections at the end."""
        counts = self.gate.counts()
        self.accounting.gate = counts
        for reason in IMAGE_DROP_REASONS:
            if counts[reason]:
                self.accounting.skipped[reason] = counts[reason]
        pending = self.gate.pending()[0]
        if pending:
            self.accounting.skipped[PENDING_AT_END] = pending
            self.accounting.examples.setdefault(
                PENDING_AT_END, f"{pending} image(s) still waiting for detections within sync_slop at the end")
        for reason in ("sync_image_overflow", "sync_image_unmatched", "sync_image_reset"):
            if counts[reason]:
                self.accounting.examples.setdefault(
                    reason, f"{counts[reason]} image(s) got no detection set (see the gate counts)")


def _progress(total: int, enabled: bool, description: str):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is a dev/train extra; without it the summary still reports progress at the end
        return None
    return tqdm(total=total, unit="img", desc=description, leave=False)


def _read(messages, accounting: FrameAccounting, allow_truncated: bool):
    """The messages of a reader's iterator, ending early (``read_error``) at a storage error when allowed."""
    while True:
        try:
            message = next(messages, None)
        except BagError as error:
            if not allow_truncated:
                raise
            accounting.read_error = str(error)
            return
        if message is None:
            return
        yield message


def _index_detections(reader: BagReader, inputs: Inputs, pairing: _Pairing, allow_truncated: bool) -> None:
    """Offline mode's first pass: every detections message into the gate's stamp index (nothing pairs yet)."""
    for message in _read(reader.messages([inputs.detections_topic]), pairing.accounting, allow_truncated):
        pairing.on_detections(message)


def iter_frames(reader: BagReader, inputs: Inputs, settings, accounting: FrameAccounting,
                allow_truncated: bool = False, progress: bool = True, live_sync: bool = False):
    """Yield the paired ``Frame``s of the bag in image order (offline pairing), or with ``live_sync`` in the
    order the node would process them (module docstring).

    A storage error part-way (a truncated file) raises BagError, or with ``allow_truncated`` ends the frames
    there and records ``accounting.read_error``.
    """
    pairing = _Pairing(inputs, settings, accounting, live_sync)
    offline = inputs.detections_topic is not None and not live_sync
    if offline:
        _index_detections(reader, inputs, pairing, allow_truncated)
    topics = [t for t in inputs.topics() if not (offline and t == inputs.detections_topic)]
    bar = _progress(reader.topics[inputs.image_topic].count, progress, "frames")
    try:
        for message in _read(reader.messages(topics), accounting, allow_truncated):
            if message.topic == inputs.camera_info_topic:
                pairing.on_camera_info(message)
                continue
            if message.topic == inputs.detections_topic:
                ready = pairing.on_detections(message)
            else:
                index = accounting.images
                accounting.images += 1
                if bar is not None:
                    bar.update(1)
                if message.msg is None:
                    accounting.skip("bad_image:undeserialisable", f"image {index}: {message.error}")
                    continue
                ready = pairing.on_image(index, message)
            for index, image_message, detections in ready:
                frame = pairing.frame(index, image_message, detections)
                if frame is not None:
                    yield frame
    finally:
        if bar is not None:
            bar.close()
    pairing.finish()
