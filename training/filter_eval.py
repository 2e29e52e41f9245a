"""The temporal filter on rendered sequences, with and without it (``python -m training.filter_eval --out DIR``).

Each sequence (``training.sequences``: ``orbit``, a camera moving around still objects, and ``turn``, one object
turning in front of a still camera) is rendered once, every frame goes through ``StarMapPipeline.process``
(perspective crops from the camera's K, as the node with camera_info) once, and then through a fresh
``runtime.refine.FrameRefiner`` per filter setting (``temporal_filter`` none and so3, the confidence model
beside the ONNX model when there is one), as the node and ``starmap-bag run`` do.

Figures per sequence and setting, over every (frame, object) with ground truth: MedErr (degrees; an object
without an estimate counts as error pi), Acc@pi/6, and the frame-to-frame jitter: over consecutive frames
where the object has an output in both, |angle(out_t, out_{t-1}) - angle(true_t, true_{t-1})| (degrees), its
median (the issue's figure) and mean (``core.metrics.frame_jitter``, the code ``starmap-bag eval`` uses too).
Written to ``--out``: ``filter.md`` and ``filter.json`` (which also holds each sequence's errors per (frame,
object), degrees, in frame order: ``errors_deg``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np

from starmap_ros.core import metrics
from starmap_ros.core.boxes import Boxes
from starmap_ros.core.geometry import rotation_error
from starmap_ros.core.so3_filter import FilterConfig
from starmap_ros.core.tables import markdown_table
from starmap_ros.runtime.refine import FrameRefiner, RefineConfig
from training.sequences import SEQUENCE_KINDS, SequenceConfig, SequenceFrame, render_sequence

SETTINGS = ("none", "so3")


def sequence_outputs(frames: list[SequenceFrame], results, refiner: FrameRefiner) -> list[dict[int, np.ndarray]]:
    """Per frame: {scene object index: output rotation (3, 3), optical frame, or None} after the refiner."""
    out = []
    for frame, (result, boxes) in zip(frames, results):
        refined = refiner.refine(result, boxes, frame.stamp_ns)
        out.append({int(k): o.rotation_optical for k, o in zip(frame.object_indices, refined.objects)})
    return out


def per_object_values(frames: list[SequenceFrame], outputs: list[dict[int, np.ndarray]]
                      ) -> tuple[list[float], list[float]]:
    """(errors, jitter) in radians: one error per (frame, object) with ground truth (pi without an output), one
    jitter value (``core.metrics.frame_jitter``) per consecutive pair of frames where the object has an output
    in both."""
    truth = [dict(zip(frame.object_indices.tolist(), frame.rotations_optical)) for frame in frames]
    errors = []
    for true_of, output_of in zip(truth, outputs):
        for k, true in true_of.items():
            found = output_of.get(k)
            errors.append(math.pi if found is None else rotation_error(found, true))
    return errors, metrics.frame_jitter(truth, outputs).tolist()


def figures(errors, jitter) -> dict:
    """n, MedErr and mean error (deg), Acc@pi/6, jitter median / mean (deg) and the number of pairs, from radians
    (a missing estimate is an error of pi in both)."""
    err = np.asarray(errors, dtype=np.float64)
    jit = metrics.jitter_summary(jitter)
    return {"n": int(err.size), "med_err_deg": float(np.degrees(np.median(err))),
            "mean_err_deg": float(np.degrees(np.mean(err))), "acc_pi6": float(np.mean(err <= math.pi / 6)),
            "jitter_median_deg": jit["jitter_median_deg"], "jitter_mean_deg": jit["jitter_mean_deg"],
            "pairs": jit["jitter_pairs"]}


def process_sequences(pipeline, configs: list[SequenceConfig]) -> list[tuple[SequenceConfig, list, list]]:
    """Render each sequence and run every frame through the pipeline once: [(config, frames, [(result, boxes)])],
    the raw estimates any number of filter settings are then scored on (``score_sequences``)."""
    processed = []
    for config in configs:
        frames = render_sequence(config)
        results = []
        for frame in frames:
            boxes = Boxes(frame.boxes, np.ones(len(frame.boxes)), frame.categories)
            results.append((pipeline.process(frame.image, boxes, intrinsics=frame.intrinsics), boxes))
        processed.append((config, frames, results))
    return processed


def score_sequences(processed, model_path, filter_config: FilterConfig, min_confidence: float = 0.0,
                    settings=SETTINGS) -> dict:
    """{sequence name: {setting: figures}} for ``process_sequences``' output, and the pooled figures of every
    setting under "all_<kind>" and "all"; ``settings``: which of ``SETTINGS`` to score."""
    groups = ["all", *sorted({f"all_{c.kind}" for c, _, _ in processed})]
    pooled = {(g, s): ([], []) for g in groups for s in settings}  # errors, jitter pooled over sequences
    report = {}
    for config, frames, results in processed:
        name = f"{config.kind}_seed{config.seed}"
        report[name] = {}
        for setting in settings:
            refiner = FrameRefiner.for_model(model_path, RefineConfig(setting, min_confidence, filter_config))
            errors, jitter = per_object_values(frames, sequence_outputs(frames, results, refiner))
            # per (frame, object) in frame order: where a median moved, the trace shows why (filter.json only)
            report[name][setting] = {**figures(errors, jitter),
                                     "errors_deg": np.round(np.degrees(errors), 2).tolist()}
            for group in ("all", f"all_{config.kind}"):
                pooled[group, setting][0].extend(errors)  # pairs never cross a sequence boundary
                pooled[group, setting][1].extend(jitter)
        report[name]["confidence"] = refiner.note
    for group in groups[::-1]:
        report[group] = {s: figures(*pooled[group, s]) for s in settings}
    return report


def evaluate_sequences(pipeline, configs: list[SequenceConfig], model_path, filter_config: FilterConfig,
                       min_confidence: float = 0.0) -> dict:
    """``score_sequences`` of ``process_sequences``: one filter setting."""
    return score_sequences(process_sequences(pipeline, configs), model_path, filter_config, min_confidence)


def markdown(report: dict, header: str) -> str:
    rows = []
    for name, settings in report.items():
        if name == "config":
            continue
        for setting in SETTINGS:
            m = settings[setting]
            rows.append([name, setting, str(m["n"]), f"{m['med_err_deg']:.1f}", f"{m['mean_err_deg']:.1f}",
                         f"{m['acc_pi6']:.3f}",
                         f"{m['jitter_median_deg']:.2f}", f"{m['jitter_mean_deg']:.2f}", str(m["pairs"])])
        none, so3 = settings["none"]["jitter_median_deg"], settings["so3"]["jitter_median_deg"]
        rows.append([name, "cut (none / so3)", "", "", "", "", f"{none / so3:.2f}x" if so3 > 0 else "-", "", ""])
    table = markdown_table(["sequence", "temporal_filter", "n", "MedErr (deg)", "mean error (deg)", "Acc@pi/6",
                            "jitter median (deg)", "jitter mean (deg)", "pairs"], rows)
    return "\n".join([header, "", *table, ""])


def add_sequence_arguments(p: argparse.ArgumentParser) -> None:
    """The flags that choose the model and the rendered sequences (shared with ``training.filter_grid``)."""
    p.add_argument("--model", default="", help="ONNX model (default: the shipped starmap_default.onnx)")
    p.add_argument("--kinds", nargs="+", choices=SEQUENCE_KINDS, default=list(SEQUENCE_KINDS),
                   help="sequence kinds (default: orbit turn)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="one sequence per kind and seed")
    p.add_argument("--frames", type=int, default=40, help="frames per sequence")
    p.add_argument("--rate", type=float, default=10.0, help="frame rate (Hz)")
    p.add_argument("--arc-deg", type=float, default=40.0, help="orbit: the camera's sweep in degrees")
    p.add_argument("--turn-deg", type=float, default=90.0, help="turn: the object's turn in degrees")
    p.add_argument("--min-confidence", type=float, default=0.0, help="hide estimates below this confidence")
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads")


def sequence_configs(args: argparse.Namespace) -> list[SequenceConfig]:
    """One ``SequenceConfig`` per (kind, seed) of ``add_sequence_arguments``' flags (ValueError if invalid)."""
    return [SequenceConfig(kind=k, frames=args.frames, rate=args.rate, arc_deg=args.arc_deg, turn_deg=args.turn_deg,
                           seed=s) for k in args.kinds for s in args.seeds]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.filter_eval", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path, help="folder for filter.md and filter.json")
    add_sequence_arguments(p)
    p.add_argument("--gain", type=float, default=FilterConfig.gain, help="filter gain per confidence-1 frame")
    p.add_argument("--gate-deg", type=float, default=math.degrees(FilterConfig.gate_angle),
                   help="filter gate in degrees (larger jumps are held back)")
    p.add_argument("--velocity-gain", type=float, default=FilterConfig.velocity_gain,
                   help="angular-velocity gain of the filter (default: the filter's; 0 = no velocity estimate)")
    p.add_argument("--follow-deg", type=float, default=math.degrees(FilterConfig.follow_angle or 0.0),
                   help="innovation (degrees) at which the gain reaches 1 (default: the filter's; 0 = off, the fixed "
                        "gain)")
    p.add_argument("--jump-frames", type=int, default=FilterConfig.jump_frames,
                   help="consistent held-back frames after which a jump is accepted")
    return p


def main(argv=None) -> int:
    from starmap_ros.runtime.package_files import resolve_model_path
    from starmap_ros.runtime.pipeline import StarMapPipeline
    from starmap_ros.runtime.session import StarMapSession

    args = build_parser().parse_args(argv)
    model_path = resolve_model_path(args.model)
    try:
        filter_config = FilterConfig(gain=args.gain, gate_angle=math.radians(args.gate_deg),
                                     jump_frames=args.jump_frames,
                                     follow_angle=math.radians(args.follow_deg) or None,
                                     velocity_gain=args.velocity_gain)
        configs = sequence_configs(args)
    except ValueError as error:
        print(f"filter_eval: {error}", file=sys.stderr)
        return 2
    pipeline = StarMapPipeline(StarMapSession(model_path, threads=args.threads))
    report = evaluate_sequences(pipeline, configs, model_path, filter_config, args.min_confidence)
    report["config"] = {"model": str(model_path), "filter": asdict(filter_config), "frames": args.frames,
                        "rate_hz": args.rate, "arc_deg": args.arc_deg, "turn_deg": args.turn_deg,
                        "min_confidence": args.min_confidence}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "filter.json").write_text(json.dumps(report, indent=1) + "\n")
    header = (f"# Temporal filter on rendered sequences\n\nModel `{model_path}`; filter {asdict(filter_config)}; "
              f"{args.frames} frames at {args.rate} Hz per sequence; orbit sweep {args.arc_deg} deg, turn "
              f"{args.turn_deg} deg. MedErr counts an object without an output as error pi; jitter = "
              f"|angle between consecutive outputs - true change|. Command: `python -m training.filter_eval "
              f"{' '.join(argv if argv is not None else sys.argv[1:])}`")
    (args.out / "filter.md").write_text(markdown(report, header))
    print(markdown(report, header))
    return 0


if __name__ == "__main__":
    sys.exit(main())
