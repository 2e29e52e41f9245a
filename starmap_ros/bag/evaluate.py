"""Comparing predictions with the ground truth a bag carries: the paper's metrics per category.

Ground truth in a bag (as ``training.demo_bag`` writes it, and as users can record it):
- object orientations: a geometry_msgs/PoseArray per image (header stamp = the image's), one pose per
  detection in detection order, orientation = the object's canonical frame in the camera optical frame;
  the zero quaternion marks a detection without ground truth (it is left out);
- keypoints: a sensor_msgs/PointCloud2 per image with the node's keypoint record layout
  (``pointcloud.KEYPOINT_DTYPE``): ``object_index`` = detection index, ``keypoint_id`` = the template index
  of the category's keypoint, ``u``, ``v`` in image pixels; a keypoint is visible when ``score`` > 0 (the
  generator writes 1 visible, 0 hidden or outside the image);
- the category of each detection comes from the detection topic's class id (mapped by the run's
  ``class_names``), and the PCK box size from its box.
Predictions and ground truth match by image stamp (nanoseconds) and detection index. A ground-truth object
without a prediction (its frame was skipped, or the box was rejected) is a failure in every headline figure
and is counted under ``unmatched``. Rotation errors use ``geometry.rotation_error`` (radians), metrics
``starmap_ros.core.metrics`` (failures = error pi; the paper's variant without failures beside it).

Frame-to-frame jitter (``metrics.frame_jitter``, as ``training.filter_eval`` computes it): the ground-truth
frames are the stamps with orientation ground truth, in stamp order; an object is the same across frames when
its category and its detection id (``Detection2D.id``), or without an id its detection index, are the same (the
demo bag writes its detections in a fixed scene order and no ids). A pair counts where the object has ground
truth and an orientation estimate in both frames.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.storage import BagError
from starmap_ros.bag.topics import DETECTION_ARRAY_TYPE, POINTCLOUD_TYPE, pointcloud_fields, select_detections_topic
from starmap_ros.core import metrics
from starmap_ros.core.geometry import matrix_from_quaternion, rotation_error
from starmap_ros.core.symmetry import up_axis_angle
from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.pointcloud import pointcloud2_to_structured
from starmap_ros.runtime.input_gate import stamp_to_ns

POSE_ARRAY_TYPE = "geometry_msgs/msg/PoseArray"
KEYPOINT_FIELDS = ("object_index", "keypoint_id", "u", "v", "score")
PCK_ALPHA = 0.1


@dataclass(frozen=True)
class PredictedObject:
    """One processed detection. rotation: (3, 3) canonical -> optical frame, or None without an estimate;
    keypoints_xy (K, 2) image px, keypoint_ids (K,) template index or -1, keypoint_scores (K,)."""

    stamp_ns: int
    detection_index: int
    category: str
    rotation: np.ndarray | None
    keypoints_xy: np.ndarray
    keypoint_ids: np.ndarray
    keypoint_scores: np.ndarray
    box: np.ndarray


@dataclass(frozen=True)
class GroundTruthObject:
    """Ground truth of one detection: rotation (3, 3) optical frame (None = no orientation ground truth),
    keypoints_xy (K, 2) image px and visible (K,) indexed by template id; box (4,) image px or None;
    detection_id: the detection's own id ("" = none)."""

    stamp_ns: int
    detection_index: int
    category: str
    rotation: np.ndarray | None
    keypoints_xy: np.ndarray
    visible: np.ndarray
    box: np.ndarray | None
    detection_id: str = ""


def predicted_from_result(stamp_ns: int, obj) -> PredictedObject:
    """A PredictedObject from a pipeline ``ObjectResult``."""
    return PredictedObject(int(stamp_ns), int(obj.detection_index), str(obj.category), obj.rotation_optical,
                           np.asarray(obj.keypoints_xy, dtype=np.float64).reshape(-1, 2),
                           np.asarray(obj.keypoint_ids).reshape(-1),
                           np.asarray(obj.keypoint_scores).reshape(-1), np.asarray(obj.box, dtype=np.float64))


def predicted_from_record(record: dict) -> PredictedObject:
    """A PredictedObject from one results.jsonl line (see ``run.object_record``)."""
    rotation = record.get("rotation_optical")
    keypoints = record["keypoints"]
    return PredictedObject(int(record["stamp_ns"]), int(record["detection_index"]), str(record["category"]),
                           None if rotation is None else np.asarray(rotation, dtype=np.float64).reshape(3, 3),
                           np.asarray(keypoints["xy"], dtype=np.float64).reshape(-1, 2),
                           np.asarray(keypoints["ids"], dtype=np.int64).reshape(-1),
                           np.asarray(keypoints["scores"], dtype=np.float64).reshape(-1),
                           np.asarray(record["box"], dtype=np.float64))


def load_predictions(out_dir) -> tuple[dict[tuple[int, int], PredictedObject], dict]:
    """Predictions keyed by (stamp_ns, detection_index) from a ``starmap-bag run`` folder, and its summary."""
    out = Path(out_dir)
    results, summary_path = out / "results.jsonl", out / "summary.json"
    if not results.is_file() or not summary_path.is_file():
        raise BagError(f"{out} is not a finished `starmap-bag run` output (results.jsonl and summary.json "
                       "missing): run `starmap-bag run BAG --out {out}` first")
    predictions = {}
    with results.open(encoding="utf-8") as handle:
        for number, line in enumerate(handle, start=1):
            if not line.strip():
                continue
            try:
                obj = predicted_from_record(json.loads(line))
            except (KeyError, TypeError, ValueError) as error:
                raise BagError(f"{results}:{number}: not a result record ({error})") from error
            predictions[(obj.stamp_ns, obj.detection_index)] = obj
    return predictions, json.loads(summary_path.read_text(encoding="utf-8"))


def _pick(reader: BagReader, given, types, what: str, flag: str, need_fields=None) -> str | None:
    if given:
        return reader.select_topic(given, types, what, flag)
    candidates = [n for n, t in reader.topics.items() if t.msgtype in types and t.count > 0
                  and not n.startswith("/starmap_node/")]
    if need_fields:
        candidates = [n for n in candidates if set(need_fields) <= pointcloud_fields(reader, n)]
    if not candidates:
        return None
    return reader.select_topic(None, types, what, flag, candidates=candidates)


def _pose_table(reader: BagReader, topic: str) -> dict[tuple[int, int], np.ndarray | None]:
    table = {}
    for message in reader.messages([topic]):
        if message.msg is None:
            continue
        stamp = stamp_to_ns(message.msg.header.stamp)
        for index, pose in enumerate(message.msg.poses):
            q = pose.orientation
            quat = np.array([q.x, q.y, q.z, q.w], dtype=np.float64)
            table[(stamp, index)] = None if np.linalg.norm(quat) < 1e-9 else matrix_from_quaternion(quat)
    return table


def _keypoint_table(reader: BagReader, topic: str) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    table = {}
    for message in reader.messages([topic]):
        if message.msg is None:
            continue
        stamp = stamp_to_ns(message.msg.header.stamp)
        points = pointcloud2_to_structured(message.msg).reshape(-1)
        for index in np.unique(points["object_index"]):
            rows = points[points["object_index"] == index]
            ids = rows["keypoint_id"].astype(np.int64)
            size = int(ids.max()) + 1 if ids.size else 0
            xy = np.full((size, 2), np.nan)
            visible = np.zeros(size, dtype=bool)
            valid = ids >= 0
            xy[ids[valid]] = np.stack([rows["u"], rows["v"]], axis=1)[valid]
            visible[ids[valid]] = rows["score"][valid] > 0
            table[(stamp, int(index))] = (xy, visible)
    return table


def _detection_table(reader: BagReader, topic: str) -> dict[tuple[int, int], tuple[str, np.ndarray, str]]:
    table = {}
    kind = reader.topics[topic].msgtype
    for message in reader.messages([topic]):
        if message.msg is None:
            continue
        stamp = stamp_to_ns(message.msg.header.stamp)
        boxes = boxes_from_detection2d_array(message.msg) if kind == DETECTION_ARRAY_TYPE \
            else boxes_from_box_table(message.msg)
        for index in range(len(boxes)):
            table[(stamp, index)] = (boxes.class_ids[index], np.array(boxes.xyxy[index]), boxes.ids[index])
    return table


def load_ground_truth(path, pose_topic=None, keypoints_topic=None, detections_topic=None,
                      class_names: dict[str, str] | None = None) -> tuple[dict, dict]:
    """Ground-truth objects keyed by (stamp_ns, detection_index), and {"pose_topic", ...} used.

    Topics are found by type (PoseArray; keypoint-record PointCloud2; Detection2DArray or box table) unless
    named. Raises BagError when the bag has neither orientation nor keypoint ground truth.
    """
    class_names = dict(class_names or {})
    with BagReader(path) as reader:
        pose_topic = _pick(reader, pose_topic, (POSE_ARRAY_TYPE,), "ground-truth pose", "--gt-pose-topic")
        keypoints_topic = _pick(reader, keypoints_topic, (POINTCLOUD_TYPE,), "ground-truth keypoints",
                                "--gt-keypoints-topic", KEYPOINT_FIELDS)
        detections_topic = select_detections_topic(reader, detections_topic, required=False)
        if pose_topic is None and keypoints_topic is None:
            raise BagError(f"bag {path} has no ground truth (a PoseArray, or a PointCloud2 with the fields "
                           f"{list(KEYPOINT_FIELDS)}); its topics are:\n" + reader.describe_topics())
        poses = _pose_table(reader, pose_topic) if pose_topic else {}
        keypoints = _keypoint_table(reader, keypoints_topic) if keypoints_topic else {}
        detections = _detection_table(reader, detections_topic) if detections_topic else {}
    objects = {}
    for key in sorted(set(poses) | set(keypoints)):
        class_id, box, detection_id = detections.get(key, ("", None, ""))
        xy, visible = keypoints.get(key, (np.zeros((0, 2)), np.zeros(0, dtype=bool)))
        objects[key] = GroundTruthObject(key[0], key[1], class_names.get(class_id, class_id), poses.get(key),
                                         xy, visible, box, detection_id)
    used = {"pose_topic": pose_topic, "keypoints_topic": keypoints_topic,
            "detections_topic": detections_topic}
    return objects, used


def _box_size(gt: GroundTruthObject, pred: PredictedObject | None) -> float | None:
    box = gt.box if gt.box is not None else (pred.box if pred is not None else None)
    if box is None:
        return None
    return float(max(box[2] - box[0], box[3] - box[1]))


def _category(gt: GroundTruthObject, pred: PredictedObject | None) -> str:
    """The ground truth's category, else (no class id in the bag) the prediction's."""
    return pred.category if pred is not None and not gt.category else gt.category


def jitter_by_category(predictions: dict, ground_truth: dict) -> dict[str, np.ndarray]:
    """{category: ``metrics.frame_jitter`` values (radians)} over the ground-truth frames in stamp order; an
    object's identity across frames is its category and detection id (its detection index without one)."""
    truth: dict[str, dict[int, dict]] = {}
    outputs: dict[str, dict[int, dict]] = {}
    for key, gt in ground_truth.items():
        if gt.rotation is None:
            continue
        pred = predictions.get(key)
        category = _category(gt, pred)
        identity = gt.detection_id or gt.detection_index
        truth.setdefault(category, {}).setdefault(gt.stamp_ns, {})[identity] = gt.rotation
        outputs.setdefault(category, {}).setdefault(gt.stamp_ns, {})[identity] = (
            None if pred is None else pred.rotation)
    stamps = sorted({gt.stamp_ns for gt in ground_truth.values() if gt.rotation is not None})
    return {c: metrics.frame_jitter([truth[c].get(s, {}) for s in stamps], [outputs[c].get(s, {}) for s in stamps])
            for c in truth}


def evaluate(predictions: dict, ground_truth: dict, alpha: float = PCK_ALPHA) -> dict:
    """Metrics per category and overall. predictions / ground_truth: {(stamp_ns, index): object}.

    Returns {"categories": {name: block}, "all": block, "mean": {...}, "unmatched": {...},
    "errors_deg": {name: [...]}} where a block has the ``metrics.rotation_metrics`` keys plus
    pck_learned, pck_oracle (fractions), pck_total (visible keypoints), keypoints_per_object, up_med_err_deg
    (median angle between the predicted and true canonical up axes, degrees: the tilt error, which a rotation
    about the object's own up axis, such as a bottle turned by its symmetry, does not change) and the
    frame-to-frame jitter (``metrics.jitter_summary``: jitter_median_deg, jitter_mean_deg, jitter_pairs).
    """
    errors: dict[str, list[float]] = {}
    up_errors: dict[str, list[float]] = {}
    pck_l: dict[str, list[int]] = {}
    pck_o: dict[str, list[int]] = {}
    kp_counts: dict[str, list[int]] = {}
    unmatched = 0
    for key, gt in ground_truth.items():
        pred = predictions.get(key)
        category = _category(gt, pred)
        unmatched += pred is None
        if gt.rotation is not None:
            err = float("nan") if pred is None or pred.rotation is None else rotation_error(pred.rotation,
                                                                                             gt.rotation)
            errors.setdefault(category, []).append(err)
            up = float("nan") if pred is None or pred.rotation is None else up_axis_angle(pred.rotation, gt.rotation)
            up_errors.setdefault(category, []).append(up)
        if pred is not None:
            kp_counts.setdefault(category, []).append(int(pred.keypoints_xy.shape[0]))
        size = _box_size(gt, pred)
        if gt.visible.any() and size is not None and size > 0:
            total = int(gt.visible.sum())
            if pred is None:
                learned = oracle = (0, total)
            else:
                learned = metrics.pck_learned(pred.keypoints_xy, pred.keypoint_ids, pred.keypoint_scores,
                                              gt.keypoints_xy, gt.visible, size, alpha)
                oracle = metrics.pck_oracle(pred.keypoints_xy, gt.keypoints_xy, gt.visible, size, alpha)
            for table, (correct, count) in ((pck_l, learned), (pck_o, oracle)):
                acc = table.setdefault(category, [0, 0])
                acc[0] += correct
                acc[1] += count
    jitter = jitter_by_category(predictions, ground_truth)
    categories = sorted(set(errors) | set(pck_l) | set(kp_counts))
    blocks = {c: _block(errors.get(c, []), pck_l.get(c), pck_o.get(c), kp_counts.get(c, []), jitter.get(c, []),
                        up_errors.get(c, [])) for c in categories}
    everything = _block([e for v in errors.values() for e in v], _sum(pck_l.values()), _sum(pck_o.values()),
                        [k for v in kp_counts.values() for k in v], [j for v in jitter.values() for j in v],
                        [u for v in up_errors.values() for u in v])
    extra = sum(1 for k in predictions if k not in ground_truth)
    return {
        "categories": blocks,
        "all": everything,
        "mean": metrics.category_mean(blocks, MEAN_KEYS),
        "unmatched": {"ground_truth_without_prediction": int(unmatched),
                      "predictions_without_ground_truth": extra,
                      "ground_truth_objects": len(ground_truth), "predictions": len(predictions)},
        "errors_deg": {c: [float(np.degrees(e)) if np.isfinite(e) else None for e in errors.get(c, [])]
                       for c in categories},
        "pck_alpha": alpha,
    }


def _sum(pairs) -> list[int] | None:
    pairs = list(pairs)
    return [sum(p[0] for p in pairs), sum(p[1] for p in pairs)] if pairs else None


def _block(errors: list[float], pck_learned, pck_oracle, keypoint_counts: list[int], jitter, up_errors=()) -> dict:
    block = metrics.rotation_metrics(np.asarray(errors, dtype=np.float64))
    up = np.asarray(up_errors, dtype=np.float64)
    # failures (NaN) count as pi, as in MedErr
    block["up_med_err_deg"] = float(np.degrees(np.median(np.where(np.isfinite(up), up, np.pi)))) if up.size \
        else float("nan")
    block["failure_rate"] = block["n_failed"] / block["n"] if block["n"] else float("nan")
    block["pck_learned"] = pck_learned[0] / pck_learned[1] if pck_learned and pck_learned[1] else float("nan")
    block["pck_oracle"] = pck_oracle[0] / pck_oracle[1] if pck_oracle and pck_oracle[1] else float("nan")
    block["pck_total"] = int(pck_learned[1]) if pck_learned else 0
    block["keypoints_per_object"] = float(np.mean(keypoint_counts)) if keypoint_counts else float("nan")
    block.update(metrics.jitter_summary(jitter))
    return block


MEAN_KEYS = ("med_err_deg", "acc_pi6", "acc_pi18", "pck_learned", "pck_oracle")


METRICS = {
    # name -> (key in the "all" block, True when larger is better)
    "acc_pi6": ("acc_pi6", True),
    "acc_pi18": ("acc_pi18", True),
    "med_err_deg": ("med_err_deg", False),
    "pck_learned": ("pck_learned", True),
    "pck_oracle": ("pck_oracle", True),
    "failure_rate": ("failure_rate", False),
    "keypoints_per_object": ("keypoints_per_object", True),
}


def metric_value(result: dict, name: str) -> float:
    """The overall value of metric ``name`` (one of ``METRICS``) from an ``evaluate`` result."""
    if name not in METRICS:
        raise ValueError(f"metric must be one of {sorted(METRICS)}, got {name!r}")
    return float(result["all"][METRICS[name][0]])
