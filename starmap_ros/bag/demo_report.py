"""The demo report folder: one README.md with the run, the metrics, the tuning and overlay images.

    python -m starmap_ros.bag.demo_report --bag data/demo/demo_bag --run data/demo/run --tune data/demo/tune \
        --out reports/demo

Reads what ``starmap-bag run`` (OUT/summary.json, results.jsonl), ``starmap-bag eval`` (OUT/eval/eval.json and
its plots) and ``starmap-bag tune`` (tune.json, its plots, starmap_tuned.yaml) wrote, copies the plots, draws
``--overlays`` frames of the bag with the predicted boxes, keypoints and axes (``result_messages.
draw_debug_image``) and ground-truth keypoints (white crosses), and prints the README's path.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np

from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.report import metrics_table, tune_markdown
from starmap_ros.bag.storage import BagError
from starmap_ros.ros.image_codec import compressed_image_to_array, image_to_array
from starmap_ros.ros.pointcloud import pointcloud2_to_structured
from starmap_ros.ros.result_messages import draw_debug_image
from starmap_ros.runtime.input_gate import stamp_to_ns
from starmap_ros.runtime.results import FrameResult, FrameTiming, ObjectResult


def _read_json(path: Path, made_by: str) -> dict:
    if not path.is_file():
        raise BagError(f"{path} is missing: run `{made_by}` first")
    return json.loads(path.read_text(encoding="utf-8"))


def _object_from_record(record: dict) -> ObjectResult:
    """An ObjectResult rebuilt from a results.jsonl line (enough for drawing)."""
    k = record["keypoints"]
    rotation = record["rotation_optical"]
    return ObjectResult(
        detection_index=record["detection_index"], box=np.asarray(record["box"], float),
        class_id=record["class_id"], category=record["category"], detection_score=record["detection_score"],
        status=record["status"], keypoints_xy=np.asarray(k["xy"], float).reshape(-1, 2),
        keypoint_scores=np.asarray(k["scores"], float), keypoint_ids=np.asarray(k["ids"], np.int64),
        canview=np.asarray(k["canview"], float).reshape(-1, 3), depth=np.asarray(k["depth"], float),
        rotation_optical=None if rotation is None else np.asarray(rotation),
        quaternion=None if record["quaternion"] is None else np.asarray(record["quaternion"]))


def _records_by_stamp(run_dir: Path) -> dict[int, list[dict]]:
    frames: dict[int, list[dict]] = {}
    with (run_dir / "results.jsonl").open(encoding="utf-8") as handle:
        for line in handle:
            if line.strip():
                record = json.loads(line)
                frames.setdefault(int(record["stamp_ns"]), []).append(record)
    return frames


def draw_overlays(bag, run_dir: Path, summary: dict, out_dir: Path, count: int,
                  gt_topic: str | None) -> list[Path]:
    """Draw ``count`` evenly spaced processed frames; returns the PNG paths."""
    records = _records_by_stamp(run_dir)
    if not records or count <= 0:
        return []
    stamps = sorted(records)
    chosen = {stamps[int(i)] for i in np.linspace(0, len(stamps) - 1, min(count, len(stamps)))}
    image_topic = summary["inputs"]["image_topic"]
    images, gt_points = {}, {}
    with BagReader(bag) as reader:
        topics = [image_topic] + ([gt_topic] if gt_topic in reader.topics else [])
        for message in reader.messages(topics):
            if message.msg is None or stamp_to_ns(message.msg.header.stamp) not in chosen:
                continue
            stamp = stamp_to_ns(message.msg.header.stamp)
            if message.topic == image_topic:
                images[stamp] = image_to_array(message.msg) if message.msgtype.endswith("/Image") \
                    else compressed_image_to_array(message.msg)
            else:
                gt_points[stamp] = pointcloud2_to_structured(message.msg).copy()
    paths = []
    for n, stamp in enumerate(sorted(images)):
        image = images[stamp]
        objects = [_object_from_record(r) for r in records[stamp]]
        frame = FrameResult(objects, {}, FrameTiming(), image.shape[:2])
        canvas = draw_debug_image(image, frame)
        for point in gt_points.get(stamp, ()):
            if point["score"] > 0:
                cv2.drawMarker(canvas, (int(round(point["u"])), int(round(point["v"]))), (255, 255, 255),
                               cv2.MARKER_CROSS, 6, 1)
        path = out_dir / f"overlay_{n:02d}.png"
        cv2.imwrite(str(path), np.ascontiguousarray(canvas[:, :, ::-1]))
        paths.append(path)
    return paths


def _copy(files, out_dir: Path) -> list[str]:
    names = []
    for path in files:
        if path.is_file():
            shutil.copy2(path, out_dir / path.name)
            names.append(path.name)
    return names


def _run_section(summary: dict) -> list[str]:
    frames, timing, objects = summary["frames"], summary["timing"], summary["objects"]
    skipped = ", ".join(f"{k}: {v}" for k, v in frames["skipped"].items()) or "none"
    fps = timing.get("frames_per_s")
    per_crop = timing.get("model_ms_per_crop")
    speed = "-" if not fps else f"{fps:.1f} frames/s, {timing['crops']} crops" + (
        f", {per_crop:.2f} ms model time per crop" if per_crop else "")
    return ["## Run", "",
            f"- bag: `{summary['bag']}` ({frames['images']} images on `{summary['inputs']['image_topic']}`, "
            f"detections `{summary['inputs']['detections_topic']}`)",
            f"- model: `{summary['model']['path']}` (input {summary['model']['input_size']} px, "
            f"{summary['model']['threads']} threads)",
            f"- frames processed: {frames['processed']}; skipped: {skipped}",
            f"- objects: {objects['total']}, with an orientation: {objects['with_estimate']}",
            f"- speed: {speed}",
            ""]


def build_report(bag, run_dir, tune_dir, out_dir, overlays: int = 4, eval_dir=None,
                 gt_keypoints_topic: str | None = None) -> Path:
    """Write ``out_dir``/README.md (with copied plots and overlays); returns its path."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    eval_dir = Path(eval_dir) if eval_dir else run_dir / "eval"
    summary = _read_json(run_dir / "summary.json", "starmap-bag run")
    result = _read_json(eval_dir / "eval.json", "starmap-bag eval")
    tune = _read_json(Path(tune_dir) / "tune.json", "starmap-bag tune") if tune_dir else None
    out_dir.mkdir(parents=True, exist_ok=True)
    gt_topic = gt_keypoints_topic or (result.get("ground_truth_topics") or {}).get("keypoints_topic")
    lines = ["# StarMap demo", "", "Synthetic objects filmed by a moving camera (`training.demo_bag`), "
             "replayed offline through the node's pipeline (`starmap-bag run`), scored against the bag's "
             "ground truth (`starmap-bag eval`), and the peak threshold tuned (`starmap-bag tune`).", ""]
    lines += _run_section(summary)
    lines += ["## Metrics", "", metrics_table(result), "",
              f"Unmatched: {result['unmatched']}. Failures (no orientation) count as an error of pi.", ""]
    for name in _copy([eval_dir / "error_histogram.png", eval_dir / "per_category.png"], out_dir):
        lines += [f"![{name}]({name})", ""]
    if tune is not None:
        lines += ["## Tuning", ""] + tune_markdown(tune).splitlines()[2:6] + [""]
        plots = sorted(Path(tune_dir).glob("tune_*.png")) + [Path(tune_dir) / "starmap_tuned.yaml"]
        for name in _copy(plots, out_dir):
            link = f"![{name}]({name})" if name.endswith(".png") else f"Tuned parameters: [{name}]({name})"
            lines += [link, ""]
    paths = draw_overlays(bag, run_dir, summary, out_dir, overlays, gt_topic)
    if paths:
        lines += ["## Overlays", "", "Boxes (green: orientation, orange: none), predicted keypoints (yellow, "
                  "ringed when a template id was assigned), axes (x red, y green, z blue), ground-truth "
                  "keypoints (white crosses).", ""] + [f"![{p.name}]({p.name})" for p in paths] + [""]
    readme = out_dir / "README.md"
    readme.write_text("\n".join(lines), encoding="utf-8")
    return readme


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description="Assemble the demo report folder (README.md, plots, overlays).")
    parser.add_argument("--bag", type=Path, required=True, help="the demo bag that was run")
    parser.add_argument("--run", type=Path, required=True, help="the `starmap-bag run` output folder")
    parser.add_argument("--eval", type=Path, default=None, help="the eval report folder (default RUN/eval)")
    parser.add_argument("--tune", type=Path, default=None, help="the `starmap-bag tune` output folder")
    parser.add_argument("--out", type=Path, default=Path("reports/demo"), help="report folder to write")
    parser.add_argument("--overlays", type=int, default=4, help="number of overlay images")
    args = parser.parse_args(argv)
    try:
        readme = build_report(args.bag, args.run, args.tune, args.out, args.overlays, args.eval)
    except (BagError, ValueError) as error:
        print(f"demo_report: error: {error}", file=sys.stderr)
        return 2
    print(readme)
    return 0


if __name__ == "__main__":
    sys.exit(main())
