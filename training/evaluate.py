"""The paper's evaluation through the node's pipeline: ``python -m training.evaluate --model M --data DIR --out R``.

Every object of a split goes through ``starmap_ros.runtime.pipeline.StarMapPipeline`` as on the robot: its box
rules, crop and normalisation (``prepare_crops``), ONNX Runtime (``starmap_ros.runtime.session``; or a torch
checkpoint with ``--checkpoint``), and its decoding, viewpoint solve and keypoint ids (``process_outputs``);
``training.eval_objects`` holds that loop, ``training.eval_summary`` the tables' numbers (scored with
``starmap_ros.core.metrics``). Figures (``eval_report`` writes them as tables):

- Table 1: PCK@alpha (alpha = 0.1 of max(h, w) of the box, image pixels) per category, learned ids (nearest
  template point of the category, ``templates.json`` of the cache) and oracle ids;
- Table 2: MedErr (degrees), Acc@pi/6, Acc@pi/18 per category and overall for the depth (similarity) and the
  weak-perspective PnP solvers; an object without a solution counts as error pi, the paper's variant (failures
  left out) beside it;
- Table 4: the same with predicted channels replaced by ground truth (``training.targets``): GT starmap,
  GT starmap + canview, GT starmap + depth, and all GT (a check of the conventions: near 0 error);
- Table 5: the same tables on the ``novel`` split (categories held out of training);
- channel errors: RMSE and correlation of canview x/y/z and depth at the ground-truth keypoint cells
  (``training.channel_errors``), which tell which channel limits the viewpoint.

Crops: each record's own (``--crop record``, default): the perspective crop with the record's camera for the
synthetic wide-camera records, the affine crop for the others (Pascal3D+ / ObjectNet3D keep theirs); ``--crop
affine`` cuts the affine crop for all, as the node without CameraInfo. Rotation errors are measured in the real
camera's optical frame (``training.eval_objects``); splits with perspective records add a table by off-axis angle.

``--flip-test`` averages each output with that of the mirrored crop (mirrored back, canview x negated).
Written to ``--out``: ``report.md``, ``report.json``, ``objects.jsonl`` (per-object errors) and PNG plots.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from starmap_ros.core.depth_refine import DEPTH_WEIGHT, REFINE_MAX_DEG, check_refine_settings
from starmap_ros.core.keypoint_ids import Template, load_templates, templates_from_json
from starmap_ros.runtime.model_spec import ModelSpec
from training.eval_objects import CROP_MODES, EvalConfig, evaluate_records
from training.eval_summary import summarize
from training.records import read_records
from training.train import target_sigma

Predictor = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class PredictorRunner:
    """A ``ModelRunner`` (what the pipeline runs) from a spec and a batched function (N, 3, S, S) -> (N, 5, G, G)."""

    spec: ModelSpec
    run: Predictor


def onnx_predictor(path: str, threads: int) -> tuple[Predictor, ModelSpec, Any]:
    from starmap_ros.runtime.session import StarMapSession

    session = StarMapSession(path, threads=threads)
    return session.run, session.spec, session


def torch_predictor(path: str, threads: int) -> tuple[Predictor, ModelSpec, Any]:
    import torch

    from training.checkpoint import load_checkpoint, model_from_checkpoint
    from training.export import spec_for_checkpoint

    torch.set_num_threads(threads)
    checkpoint = load_checkpoint(path)
    model = model_from_checkpoint(checkpoint)

    def run(batch: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(torch.from_numpy(np.ascontiguousarray(batch)))[-1].numpy()

    return run, spec_for_checkpoint(checkpoint), model


def evaluate_splits(tool: str, data: str, splits: list[str], max_objects: int | None,
                    evaluate_split: Callable[[list], list[dict]],
                    summarize_split: Callable[[list[dict]], dict] | None = None,
                    ) -> tuple[dict[str, dict], dict[str, list[dict]]]:
    """Each split of ``splits`` that has ``data/<split>.jsonl`` (its first ``max_objects`` records) through
    ``evaluate_split`` (records -> per-object dicts): returns split -> its summary (``summarize_split``, default
    StarMap's ``summarize``, plus ``seconds``) and split -> its objects. A missing split is skipped with a line
    naming it; SystemExit when none exists."""
    summarize_split = summarize_split or summarize
    summaries, objects_by_split = {}, {}
    for split in splits:
        path = os.path.join(data, f"{split}.jsonl")
        if not os.path.isfile(path):
            print(f"{tool}: no {path}; split {split!r} skipped")
            continue
        start = time.perf_counter()
        objects = evaluate_split(read_records(path)[:max_objects])
        summaries[split] = {**summarize_split(objects), "seconds": time.perf_counter() - start}
        objects_by_split[split] = objects
    if not summaries:
        raise SystemExit(f"{tool}: none of the splits {splits} exist in {data}")
    return summaries, objects_by_split


def measure_latency(predictor: Predictor, spec: ModelSpec, runs: int, batch_size: int = 1) -> dict[str, float]:
    """Inference milliseconds per call on random crops (after two warm-up calls): median and mean."""
    x = np.random.default_rng(0).standard_normal((batch_size, 3, spec.input_size, spec.input_size))
    x = x.astype(np.float32)
    for _ in range(2):
        predictor(x)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        predictor(x)
        times.append(1000.0 * (time.perf_counter() - start))
    return {
        "batch_size": batch_size,
        "runs": runs,
        "median_ms": float(np.median(times)),
        "mean_ms": float(np.mean(times)),
    }


def resolve_templates(args: argparse.Namespace, spec: ModelSpec) -> tuple[dict[str, Template], str]:
    """``--templates``, else the cache's ``templates.json``, else the model metadata's templates."""
    if args.templates:
        return load_templates(args.templates), args.templates
    cache = os.path.join(args.data, "templates.json")
    if os.path.isfile(cache):
        return load_templates(cache), cache
    return templates_from_json(spec.templates()), "model metadata"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.evaluate", description=__doc__.split("\n\n")[0])
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--model", help="ONNX model (run with ONNX Runtime, as the node does)")
    source.add_argument("--checkpoint", help="training checkpoint .pt (run with torch)")
    p.add_argument("--data", required=True, help="data cache directory with <split>.jsonl and images")
    p.add_argument(
        "--split",
        nargs="+",
        default=["test", "novel"],
        help="splits to evaluate (default: test novel; a missing split file is skipped)",
    )
    p.add_argument("--out", required=True, help="report directory (report.md, report.json, plots)")
    p.add_argument("--templates", default=None, help="templates.json (default: the cache's, else the model's)")
    p.add_argument("--threads", type=int, default=2, help="inference threads")
    p.add_argument("--batch-size", type=int, default=32, help="crops per inference call")
    p.add_argument("--threshold", type=float, default=0.05, help="starmap peak threshold")
    p.add_argument("--alpha", type=float, default=0.1, help="PCK threshold as a fraction of max(h, w) of the box")
    p.add_argument("--flip-test", action="store_true", help="average with the horizontally mirrored crop")
    p.add_argument("--depth-weight", type=float, default=DEPTH_WEIGHT,
                   help="depth solver: weight of the depth residual in its refinement, (0, 1]; 1 = the paper's "
                        "closed-form fit alone")
    p.add_argument("--refine-max-deg", type=float, default=REFINE_MAX_DEG,
                   help="depth solver: degrees the refined rotation may move from the closed-form one; 0 = none")
    p.add_argument("--crop", choices=CROP_MODES, default="record",
                   help="record: each record's own crop (perspective with the record's camera for wide-camera "
                        "records, affine otherwise); affine: the affine crop for all (the node without CameraInfo)")
    p.add_argument("--max-objects", type=int, default=None, help="evaluate only the first N objects per split")
    p.add_argument("--latency-runs", type=int, default=30, help="batch-1 timing runs (0: skip)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def main(argv: list[str] | None = None) -> dict[str, Any]:
    from training.eval_report import write_report

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_refine_settings(args.depth_weight, args.refine_max_deg)
    except ValueError as error:
        parser.error(f"--depth-weight / --refine-max-deg: {error}")
    make = onnx_predictor if args.model else torch_predictor
    predictor, spec, _ = make(args.model or args.checkpoint, args.threads)
    runner = PredictorRunner(spec, predictor)
    trained_sigma = spec.config().get("train_config", {}).get("sigma")
    config = EvalConfig(
        threshold=args.threshold,
        alpha=args.alpha,
        batch_size=args.batch_size,
        flip_test=args.flip_test,
        crop=args.crop,
        depth_weight=args.depth_weight,
        refine_max_deg=args.refine_max_deg,
        sigma=target_sigma(trained_sigma, spec.output_size),
    )
    templates, templates_source = resolve_templates(args, spec)
    report: dict[str, Any] = {
        "model": args.model or args.checkpoint,
        "data": args.data,
        "templates": templates_source,
        "config": asdict(config),
        "input_size": spec.input_size,
        "output_size": spec.output_size,
        "splits": {},
    }
    report["splits"], objects_by_split = evaluate_splits(
        "evaluate", args.data, args.split, args.max_objects,
        lambda records: evaluate_records(runner, records, args.data, templates, config, not args.no_progress))
    if args.latency_runs > 0:
        report["latency"] = measure_latency(predictor, spec, args.latency_runs)
        report["latency"]["threads"] = args.threads
    write_report(report, objects_by_split, args.out)
    print(json.dumps({split: s["rotation"]["predicted/depth"]["overall"] for split, s in report["splits"].items()}))
    return report


if __name__ == "__main__":
    main()
