"""``starmap-bag run``: the node's pipeline over a bag, offline, deterministic and at full speed.

Reads the image and detection topics (``frames``), runs the ``StarMap`` facade over the node's session: the
node's pipeline with the node's parameters, then the node's ``FrameRefiner`` (``ros.parameters.frame_refiner``,
the same code path and parameters: confidence model, ``temporal_filter``, ``min_confidence``, tracks by image
stamp), and writes the folder OUT atomically
(built in ``OUT.partial``, renamed when complete):
- ``OUT/bag/``: a rosbag2 bag (mcap or sqlite3) with the node's outputs on the node's topics and types,
  ``/starmap_node/detections`` (vision_msgs/Detection3DArray, built with the bag typestore's rosbags types),
  ``/starmap_node/keypoints`` (PointCloud2), ``/starmap_node/pose`` (PoseStamped per estimate) and
  ``/starmap_node/poses`` (PoseArray per frame). The messages are built by ``result_messages`` /
  ``detection3d_messages`` exactly as the node publishes them, with the image's header, at the image's bag
  time;
- ``OUT/results.jsonl``: one JSON object per detection of every processed frame (``object_record``);
- ``OUT/summary.json``: where every input frame went (processed, or skipped with a counted reason; see
  ``frames``), object statuses, rejected boxes, timing, the topics and parameters used, and under ``refine``
  the confidence model file used (or null), the temporal filter and the count of estimates hidden below
  ``min_confidence``.
Pairing: offline by default (each image with the detections message of its stamp anywhere in the bag, then the
nearest within sync_slop); ``live_sync`` replays the node's synchroniser in log order (``frames``). Crops:
perspective with the bag's CameraInfo (or ``assumed_hfov_deg``), else affine, as the node decides
(``ros.camera``). A frame whose detection set is empty is counted as ``no_detections``; as in the node, its
(empty) keypoints and PoseArray are still written. ``decode_error:<Exception>`` counts frames the pipeline raised on.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from starmap_ros.bag.frames import FrameAccounting, choose_inputs, iter_frames
from starmap_ros.bag.params import load_settings, settings_dict
from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.storage import BagError
from starmap_ros.bag.writer import BagWriter, atomic_directory
from starmap_ros.core.geometry import quaternion_from_matrix
from starmap_ros.ros.parameters import frame_refiner
from starmap_ros.runtime.flip_test import FlipTestRunner, with_flip_test
from starmap_ros.runtime.package_files import resolve_model_path
from starmap_ros.runtime.session import ModelLoadError, StarMapSession
from starmap_ros.starmap import StarMap

NODE_NAME = "starmap_node"
DETECTIONS_TYPE = "vision_msgs/msg/Detection3DArray"
OUTPUT_TYPES = {"detections": DETECTIONS_TYPE, "keypoints": "sensor_msgs/msg/PointCloud2",
                "pose": "geometry_msgs/msg/PoseStamped", "poses": "geometry_msgs/msg/PoseArray"}
BAG_DIR = "bag"


@dataclass(frozen=True)
class RunOptions:
    """Choices of ``run_bag`` besides the parameters: topic flags (None = by type), output storage, model
    override (None = the parameter ``model_path``), threads override, output behaviour, and ``live_sync`` (pair
as the node's live synchroniser does instead of by stamp across the whole bag)."""

    image_topic: str | None = None
    detections_topic: str | None = None
    camera_info_topic: str | None = None
    storage: str = "mcap"
    model: str | None = None
    threads: int | None = None
    node_name: str = NODE_NAME
    overwrite: bool = False
    allow_truncated: bool = False
    progress: bool = True
    live_sync: bool = False


def output_topics(node_name: str = NODE_NAME) -> dict[str, str]:
    """{topic: type} of the node's outputs written by ``run``."""
    return {f"/{node_name}/{name}": msgtype for name, msgtype in OUTPUT_TYPES.items()}


def open_session(settings, options: RunOptions) -> StarMapSession | FlipTestRunner:
    """The model of ``options.model`` or the parameter ``model_path`` (flip-tested when the parameter
    ``flip_test`` is set); BagError with the fix otherwise."""
    threads = options.threads or settings.threads
    try:
        # --model wins; otherwise the node's parameters decide, precision (fp32 / int8) included.
        path = resolve_model_path(options.model) if options.model else settings.model_file()
        return with_flip_test(StarMapSession(path, threads=threads), settings.flip_test)
    except (FileNotFoundError, ModelLoadError) as error:
        raise BagError(f"cannot load the model: {error} (pass --model MODEL.onnx)") from error


def _list(array) -> list:
    return np.asarray(array).tolist()


def _optional(array) -> list | None:
    return None if array is None else _list(array)


def object_record(frame, obj) -> dict:
    """One results.jsonl line: the frame, the detection, its status and estimate, and its keypoints
    (image px, scores, template ids, depth in crop-side units, canview in canonical units). From the refiner:
    ``confidence`` (P(rotation error < 30 deg); null without a confidence model), ``rotation_covariance``
    (3 x 3 rad^2, optical axes, or null), ``track_id``, and ``raw_quaternion`` (x, y, z, w, optical frame: the
    pipeline's own estimate where the temporal filter replaced it or min_confidence hid it; else null)."""
    raw = obj.raw_rotation_optical
    return {
        "frame": frame.index, "stamp_ns": frame.stamp_ns, "detection_index": obj.detection_index,
        "class_id": obj.class_id, "category": obj.category, "detection_score": obj.detection_score,
        "box": _list(obj.box), "status": obj.status,
        "quaternion": None if obj.quaternion is None else _list(obj.quaternion),
        "rotation_optical": None if obj.rotation_optical is None else _list(obj.rotation_optical),
        "scale": obj.scale, "residual": obj.residual,
        "confidence": obj.confidence, "rotation_covariance": _optional(obj.rotation_covariance),
        "track_id": obj.track_id, "raw_quaternion": None if raw is None else _list(quaternion_from_matrix(raw)),
        "crop": None if obj.transform is None else {"center": list(obj.transform.center),
                                                    "side": obj.transform.side},
        "keypoints": {"xy": _list(obj.keypoints_xy), "scores": _list(obj.keypoint_scores),
                      "ids": _list(obj.keypoint_ids), "depth": _list(obj.depth),
                      "canview": _list(obj.canview)},
    }


def _rclpy_header(header):
    from builtin_interfaces.msg import Time
    from std_msgs.msg import Header

    return Header(stamp=Time(sec=int(header.stamp.sec), nanosec=int(header.stamp.nanosec)),
                  frame_id=str(header.frame_id))


def detections_message(frame, result, settings, typestore):
    """The frame's vision_msgs/Detection3DArray as a rosbags message of ``typestore`` (``~/detections``)."""
    from starmap_ros.ros.detection3d_messages import detection3d_array_message

    types = typestore.types
    stamp = types["builtin_interfaces/msg/Time"](sec=int(frame.header.stamp.sec),
                                                 nanosec=int(frame.header.stamp.nanosec))
    header = types["std_msgs/msg/Header"](stamp=stamp, frame_id=str(frame.header.frame_id))
    return detection3d_array_message(result, frame.boxes, header, frame.camera, settings.object_size_map,
                                     types=types)


def frame_messages(frame, result, settings, node_name: str = NODE_NAME) -> list[tuple[str, bytes]]:
    """(topic, CDR bytes) of the rclpy-built messages the node publishes for one frame (keypoints, pose,
    poses), in its publishing order; ``~/detections`` is built apart (``detections_message``)."""
    from rclpy.serialization import serialize_message

    from starmap_ros.ros.result_messages import keypoints_message, pose_array_message, pose_stamped_messages

    header = _rclpy_header(frame.header)
    sizes = settings.object_size_map
    prefix = f"/{node_name}/"
    out = [(prefix + "keypoints", serialize_message(keypoints_message(result, header, frame.camera, sizes)))]
    poses = pose_stamped_messages(result, header, frame.camera, sizes)
    out += [(prefix + "pose", serialize_message(m)) for m in poses]
    out.append((prefix + "poses", serialize_message(pose_array_message(result, header, frame.camera, sizes))))
    return out


class _Stats:
    """Object statuses, rejected boxes and timing over the run."""

    def __init__(self):
        self.status = Counter()
        self.boxes_dropped = Counter()
        self.crops = 0
        self.estimates = 0
        self.low_confidence = 0
        self.crop_ms = self.model_ms = self.decode_ms = 0.0

    def add(self, result) -> None:
        for obj in result.objects:
            self.status[obj.status] += 1
            self.estimates += obj.has_estimate
        self.low_confidence += result.low_confidence
        for reason, count in result.dropped.items():
            self.boxes_dropped[reason] += count
        self.crops += sum(1 for o in result.objects if o.transform is not None)
        self.crop_ms += result.timing.crop_ms
        self.model_ms += result.timing.model_ms
        self.decode_ms += result.timing.decode_ms

    def as_dict(self, frames: int, wall_s: float) -> dict:
        per = max(frames, 1)
        return {
            "objects": {"total": sum(self.status.values()), "with_estimate": self.estimates,
                        "status": dict(sorted(self.status.items()))},
            "boxes_dropped": {k: v for k, v in sorted(self.boxes_dropped.items()) if v},
            "timing": {"wall_s": wall_s, "frames_per_s": frames / wall_s if wall_s > 0 else None,
                       "crops": self.crops, "crops_per_s": self.crops / wall_s if wall_s > 0 else None,
                       "crop_ms_per_frame": self.crop_ms / per, "model_ms_per_frame": self.model_ms / per,
                       "decode_ms_per_frame": self.decode_ms / per,
                       "model_ms_per_crop": self.model_ms / self.crops if self.crops else None},
        }


def _process_frames(reader, inputs, settings, starmap: StarMap, options, writer, results, accounting,
                    stats) -> None:
    config = settings.decode_config()
    for frame in iter_frames(reader, inputs, settings, accounting, options.allow_truncated, options.progress,
                             options.live_sync):
        empty = frame.boxes is not None and len(frame.boxes) == 0
        try:
            result = starmap(frame.image, frame.boxes, config, intrinsics=frame.intrinsics, stamp_ns=frame.stamp_ns)
        except Exception as error:  # a frame the pipeline cannot handle is counted, never fatal
            accounting.skip(f"decode_error:{type(error).__name__}", f"image {frame.index}: {error}")
            continue
        if empty:
            accounting.skip("no_detections", f"image {frame.index}: its detection set is empty")
        else:
            accounting.processed += 1
        stats.add(result)
        writer.write(f"/{options.node_name}/detections", frame.log_time_ns,
                     detections_message(frame, result, settings, writer.typestore))
        for topic, raw in frame_messages(frame, result, settings, options.node_name):
            # rclpy leaves CDR padding bytes undefined: a rosbags round trip zeroes them, so that the same
            # bag gives byte-identical output files
            msgtype = writer.msgtype(topic)
            writer.write(topic, frame.log_time_ns, writer.typestore.deserialize_cdr(raw, msgtype))
        for obj in result.objects:
            results.write(json.dumps(object_record(frame, obj)) + "\n")


def run_bag(bag, out, params=None, options: RunOptions | None = None) -> dict:
    """Run the pipeline over ``bag`` into the folder ``out``; returns the summary (also in summary.json).

    params: the node's parameter YAML (None = the node's defaults). Raises BagError / ParamsError /
    BagWriteError with a message that says what to fix; nothing is left at ``out`` on failure.
    """
    options = options or RunOptions()
    settings = load_settings(params)
    with BagReader(bag) as reader:
        inputs = choose_inputs(reader, settings, options.image_topic, options.detections_topic,
                               options.camera_info_topic)
        session = open_session(settings, options)
        starmap = StarMap.from_runner(session, settings.decode_config(), settings.class_name_map,
                                      refiner=open_refiner(settings, session))
        accounting, stats = FrameAccounting(), _Stats()
        start = time.perf_counter()
        with atomic_directory(out, overwrite=options.overwrite) as partial:
            with BagWriter(partial / BAG_DIR, reader.typestore, options.storage, atomic=False) as writer, \
                    (partial / "results.jsonl").open("w", encoding="utf-8") as results:
                for topic, msgtype in output_topics(options.node_name).items():
                    writer.add_topic(topic, msgtype)
                _process_frames(reader, inputs, settings, starmap, options, writer, results, accounting, stats)
            wall_s = time.perf_counter() - start
            summary = _summary(bag, reader, inputs, settings, session, options, accounting, stats, wall_s,
                               writer.counts)
            summary["refine"] = refine_summary(starmap.refiner, stats)
            (partial / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    return summary


def open_refiner(settings, session):
    """The node's FrameRefiner for the loaded model (``ros.parameters.frame_refiner``); BagError naming
    ``confidence_path`` when its file cannot be used."""
    try:
        return frame_refiner(settings, getattr(session, "path", None))
    except ValueError as error:
        raise BagError(str(error)) from error


def refine_summary(refiner, stats) -> dict:
    """summary.json's ``refine``: the confidence model file (null: none), its note, the temporal filter,
    min_confidence and the estimates it hid."""
    return {"confidence_model": None if refiner.source is None else str(refiner.source), "note": refiner.note,
            "temporal_filter": refiner.config.temporal_filter, "min_confidence": refiner.config.min_confidence,
            "low_confidence": stats.low_confidence}


def _summary(bag, reader, inputs, settings, session, options, accounting, stats, wall_s, counts) -> dict:
    summary = {
        "tool": "starmap-bag run", "bag": str(bag), "storage_files": [str(p) for p in reader.storage_files],
        "notes": list(reader.notes),
        "inputs": {"image_topic": inputs.image_topic, "image_type": inputs.image_type,
                   "detections_topic": inputs.detections_topic, "detections_kind": inputs.detections_kind,
                   "camera_info_topic": inputs.camera_info_topic,
                   "pairing": "live_sync" if options.live_sync else "by_stamp"},
        "model": {"path": str(session.path), "input_size": session.input_size,
                  "output_size": session.output_size, "threads": options.threads or settings.threads},
        "parameters": settings_dict(settings), "class_names": settings.class_name_map,
        "frames": accounting.as_dict(),
        "output": {"bag": BAG_DIR, "storage": options.storage, "topics": dict(counts),
                   "results": "results.jsonl"},
    }
    summary.update(stats.as_dict(accounting.processed + accounting.skipped.get("no_detections", 0), wall_s))
    return summary


def format_summary(summary: dict, out) -> str:
    """A few lines for the terminal: frames, skips, objects, speed, where the output is."""
    frames, timing, objects = summary["frames"], summary["timing"], summary["objects"]
    lines = [f"read {frames['images']} images from {summary['inputs']['image_topic']}"
             + (f" with detections from {summary['inputs']['detections_topic']}"
                if summary["inputs"]["detections_topic"] else " (whole-image mode)"),
             f"processed {frames['processed']} frames; skipped: "
             + (", ".join(f"{k} {v}" for k, v in frames["skipped"].items()) or "none"),
             f"objects {objects['total']}, with an orientation {objects['with_estimate']}; "
             f"statuses: {objects['status']}"]
    if timing["frames_per_s"]:
        model_ms = timing["model_ms_per_crop"]
        per_crop = f", {model_ms:.2f} ms model time per crop" if model_ms else ""
        lines.append(f"{timing['wall_s']:.2f} s: {timing['frames_per_s']:.1f} frames/s, "
                     f"{timing['crops']} crops{per_crop}")
    refine = summary.get("refine")
    if refine:
        lines.append(f"{refine['note']}; temporal_filter {refine['temporal_filter']}, "
                     f"{refine['low_confidence']} estimate(s) below min_confidence {refine['min_confidence']}")
    for note in summary["notes"]:
        lines.append(f"note: {note}")
    if frames["read_error"]:
        lines.append(f"stopped early: {frames['read_error']}")
    lines.append(f"wrote {Path(out)}/ (bag/, results.jsonl, summary.json)")
    return "\n".join(lines)
