"""Score the viewpoint classifier baseline like StarMap: ``python -m training.evaluate_classifier --checkpoint
RUN/last.pt --data DIR --split test novel --out DIR``.

Every object goes through the node's crop path as in ``training.evaluate`` (``StarMapPipeline.prepare_crops``:
box rules, the record's own crop, perspective for the synthetic wide-camera records or affine, ``--crop affine``
for all, and the ImageNet normalisation), ``--batch-size`` crops per torch call of the classifier
(``training.viewpoint_classifier``: argmax bin + offset per angle -> rotation canonical -> the crop camera's view
frame). The rotation is taken to the real camera's optical frame as the pipeline does (``view_to_optical``, then
R_v^T for a perspective crop) and compared with ``D @ SampleRecord.camera_rotation()``; a box the pipeline rejects
counts as a failure (error pi). Per object: the plain geodesic error and the symmetry-aware one (the view's
``view_symmetry``), under the key ``KEY`` where StarMap's report has "predicted/depth".

The numbers are ``training.eval_summary``'s (``rotation_summary``: per category, "mean" over categories and
"overall" pooled; ``off_axis_summary``), so a split's ``rotation[KEY]`` / ``rotation_sym[KEY]`` have the shape of
StarMap's ``rotation["predicted/depth"]`` / ``rotation_sym["predicted/depth"]``: MedErr (degrees), Acc@pi/6,
Acc@pi/18, the paper's failure-free variant, n, n_failed. The classifier has no keypoints and no channels, so
the report has no PCK, ablation or channel tables. Any split file works (test, novel, realmesh, realmesh_novel).
Written to ``--out``: ``report.json``, ``report.md`` and ``objects.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from typing import Any

import numpy as np

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.geometry import rotation_error, view_to_optical
from starmap_ros.core.perspective import real_optical_rotation
from starmap_ros.core.symmetry import Symmetry, symmetry_aware_error
from starmap_ros.core.tables import markdown_table
from starmap_ros.runtime.model_spec import ModelSpec
from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.runtime.results import REJECTED_PREFIX, STATUS_OK
from training.dataset import load_rgb
from training.eval_objects import CROP_MODES, EvalConfig, PreparedRecord, crop_kind, off_axis_deg, record_intrinsics
from training.eval_report import SPLIT_LABELS, write_report_files
from training.eval_summary import off_axis_summary, rotation_summary
from training.evaluate import PredictorRunner, evaluate_splits, measure_latency
from training.records import SampleRecord

KEY = "predicted/classifier"


def classifier_predictor(path: str, threads: int):
    """(predict: normalised crops (N, 3, S, S) -> (N, 3, 3) view-frame rotations, its ``ModelSpec``, the checkpoint)
    of a ``training.train_classifier`` checkpoint."""
    import torch

    from training.checkpoint import load_checkpoint, model_from_checkpoint
    from training.viewpoint_classifier import ViewpointClassifier, decode_rotations

    torch.set_num_threads(threads)
    checkpoint = load_checkpoint(path)
    model = model_from_checkpoint(checkpoint)
    if not isinstance(model, ViewpointClassifier):
        raise SystemExit(
            f"{path} holds a {type(model).__name__}, not a viewpoint classifier: score StarMap "
            "checkpoints with training.evaluate"
        )

    def predict(batch: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return decode_rotations(model(torch.from_numpy(np.ascontiguousarray(batch))), model.config)

    size = model.config.input_size
    return predict, ModelSpec.for_model(size, model.config.output_size), checkpoint


def _no_maps(batch: np.ndarray) -> np.ndarray:
    raise TypeError("the viewpoint classifier gives rotations, not StarMap maps: the pipeline only cuts its crops")


def prepare(pipeline: StarMapPipeline, record: SampleRecord, root: str, config: EvalConfig) -> PreparedRecord:
    """The record's crop as the node cuts it (``training.eval_objects.prepare_record`` without the targets)."""
    path = record.image_path if os.path.isabs(record.image_path) else os.path.join(root, record.image_path)
    boxes = Boxes(np.asarray(record.box, dtype=np.float64)[None], np.ones(1), (record.category,))
    crops = pipeline.prepare_crops(load_rgb(path), boxes, intrinsics=record_intrinsics(record, config))
    return PreparedRecord(record, crops, None, None)


def object_figures(prepared: PreparedRecord, rotation_view: np.ndarray | None) -> dict[str, Any]:
    """One object's figures: errors and sym_errors {KEY: radians or None}, status, crop, off-axis angle."""
    record = prepared.record
    symmetry = Symmetry.from_text(record.extra.get("view_symmetry", "none"))
    error = sym_error = None
    if rotation_view is not None:
        optical = view_to_optical(rotation_view)
        virtual = prepared.crops.transforms[0].virtual_rotation
        if virtual is not None:  # the answer is in the virtual camera: back to the real one
            optical = real_optical_rotation(optical, virtual)
        gt_optical = view_to_optical(record.camera_rotation())
        error = float(rotation_error(optical, gt_optical))
        sym_error = float(symmetry_aware_error(optical, gt_optical, symmetry))
    status = STATUS_OK if rotation_view is not None else REJECTED_PREFIX + ", ".join(prepared.crops.rejected.values())
    return {
        "category": record.category,
        "image": record.image_path,
        "status": status,
        "errors": {KEY: error},
        "sym_errors": {KEY: sym_error},
        "symmetry": symmetry.to_text(),
        "viewpoint_valid": bool(record.extra.get("viewpoint_annotated", True)),
        "crop": crop_kind(prepared),
        "off_axis_deg": off_axis_deg(record),
    }


def evaluate_records(
    pipeline: StarMapPipeline,
    predict,
    records: list[SampleRecord],
    root: str,
    config: EvalConfig,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Per-object figures of ``records``, ``config.batch_size`` crops per classifier call."""
    from tqdm import tqdm

    results = []
    for begin in tqdm(range(0, len(records), config.batch_size), disable=not progress, desc="evaluate"):
        prepared = [prepare(pipeline, r, root, config) for r in records[begin : begin + config.batch_size]]
        cropped = [p for p in prepared if p.has_crop]
        rotations = predict(np.concatenate([p.crops.batch for p in cropped])) if cropped else []
        found = {id(p): r for p, r in zip(cropped, rotations)}
        results += [object_figures(p, found.get(id(p))) for p in prepared]
    return results


def summarize(objects: list[dict]) -> dict[str, Any]:
    """A split's figures in ``training.eval_summary.summarize``'s shape, for the one key ``KEY``."""
    return {
        "n": len(objects),
        "categories": sorted({o["category"] for o in objects}),
        "rotation": {KEY: rotation_summary(objects, KEY)},
        "rotation_sym": {KEY: rotation_summary(objects, KEY, "sym_errors")},
        "crops": {kind: sum(1 for o in objects if o.get("crop") == kind) for kind in ("perspective", "affine")},
        "off_axis": off_axis_summary(objects, KEY),
    }


def _f(value: Any, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def table_lines(split: dict[str, Any]) -> list[str]:
    """Table 2 of the classifier: plain figures (failures as pi; the paper's MedErr without them) and the
    symmetry-aware ones, per category, mean and overall."""
    plain, aware = split["rotation"][KEY], split["rotation_sym"][KEY]
    header = [
        "category",
        "n",
        "failed",
        "MedErr",
        "Acc@pi/6",
        "Acc@pi/18",
        "MedErr (paper)",
        "sym. MedErr",
        "sym. Acc@pi/6",
        "sym. Acc@pi/18",
    ]
    rows = []
    for name in [*split["categories"], "mean", "overall"]:
        if name not in plain:
            continue
        p, s = plain[name], aware[name]
        counts = ["", ""] if name == "mean" else [str(p["n"]), str(p["n_failed"])]
        rows.append(
            [
                name,
                *counts,
                _f(p["med_err_deg"], 1),
                _f(p["acc_pi6"]),
                _f(p["acc_pi18"]),
                _f(p["med_err_deg_paper"], 1),
                _f(s["med_err_deg"], 1),
                _f(s["acc_pi6"]),
                _f(s["acc_pi18"]),
            ]
        )
    return markdown_table(header, rows)


def markdown(report: dict[str, Any]) -> str:
    model = report["classifier"]
    lines = [
        f"# Viewpoint classifier evaluation: `{report['model']}`",
        "",
        f"Data `{report['data']}`; input {report['input_size']} px; bins azimuth {model['azimuth_bins']}, "
        f"elevation {model['elevation_bins']}, in-plane {model['theta_bins']} (argmax bin + offset); trained "
        f"with --fold-symmetry {'on' if report['fold_symmetry'] else 'off'}; crop mode "
        f"`{report['config']['crop']}`. MedErr in degrees; failures (rejected boxes) count as error pi, MedErr "
        "(paper) leaves them out. Symmetry-aware: the error to the nearest equivalent of the ground truth "
        "under the view's symmetry (continuous: the angle between up axes).",
        "",
    ]
    if "latency" in report:
        lat = report["latency"]
        lines += [
            f"Inference latency (batch {lat['batch_size']}, {lat['threads']} threads, {lat['runs']} runs, "
            f"torch): median {lat['median_ms']:.2f} ms, mean {lat['mean_ms']:.2f} ms.",
            "",
        ]
    for name, split in report["splits"].items():
        lines += [
            f"## Split `{name}`{SPLIT_LABELS.get(name, '')}: {split['n']} objects, {split['seconds']:.1f} s",
            "",
            "### Table 2: viewpoint (direct classifier)",
            "",
            *table_lines(split),
            "",
        ]
    return "\n".join(lines)


def write_report(report: dict[str, Any], objects_by_split: dict[str, list[dict]], out_dir: str) -> None:
    """report.json, report.md (the classifier's tables) and objects.jsonl, as training.evaluate writes them."""
    write_report_files(report, objects_by_split, out_dir, markdown(report))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.evaluate_classifier", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="training.train_classifier checkpoint .pt")
    p.add_argument("--data", required=True, help="data cache directory with <split>.jsonl and images")
    p.add_argument(
        "--split",
        nargs="+",
        default=["test", "novel"],
        help="splits to evaluate (default: test novel; a missing split file is skipped)",
    )
    p.add_argument("--out", required=True, help="report directory (report.md, report.json, objects.jsonl)")
    p.add_argument("--threads", type=int, default=2, help="torch inference threads")
    p.add_argument("--batch-size", type=int, default=32, help="crops per inference call")
    p.add_argument(
        "--crop",
        choices=CROP_MODES,
        default="record",
        help="record: each record's own crop (perspective for wide-camera records); affine: for all",
    )
    p.add_argument("--max-objects", type=int, default=None, help="evaluate only the first N objects per split")
    p.add_argument("--latency-runs", type=int, default=30, help="batch-1 timing runs (0: skip)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def main(argv: list[str] | None = None) -> dict[str, Any]:
    args = build_parser().parse_args(argv)
    predict, spec, checkpoint = classifier_predictor(args.checkpoint, args.threads)
    config = EvalConfig(batch_size=args.batch_size, crop=args.crop)
    pipeline = StarMapPipeline(PredictorRunner(spec, _no_maps), config.decode_config(), templates={})
    report: dict[str, Any] = {
        "model": args.checkpoint,
        "data": args.data,
        "key": KEY,
        "classifier": checkpoint["model_config"],
        "fold_symmetry": bool(checkpoint.get("train_config", {}).get("fold_symmetry")),
        "config": {"batch_size": config.batch_size, "crop": config.crop, "crop_scale": config.crop_scale},
        "input_size": spec.input_size,
        "splits": {},
    }
    report["splits"], objects_by_split = evaluate_splits(
        "evaluate_classifier", args.data, args.split, args.max_objects,
        lambda records: evaluate_records(pipeline, predict, records, args.data, config, not args.no_progress),
        summarize)
    if args.latency_runs > 0:
        report["latency"] = {**measure_latency(predict, spec, args.latency_runs), "threads": args.threads}
    write_report(report, objects_by_split, args.out)
    print(
        json.dumps(
            {
                split: {"plain": s["rotation"][KEY]["overall"], "sym": s["rotation_sym"][KEY]["overall"]}
                for split, s in report["splits"].items()
            }
        )
    )
    return report


if __name__ == "__main__":
    main()
