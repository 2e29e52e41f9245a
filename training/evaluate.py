"""The paper's evaluation through the runtime core: ``python -m training.evaluate --model M --data DIR --out R``.

Every object of a split is cropped and normalised as the node does (``starmap_ros.core.crop``,
``ModelSpec.normalize``), run through ONNX Runtime (``starmap_ros.runtime.session``; or a torch checkpoint with
``--checkpoint``), decoded by ``starmap_ros.core.decode``, and scored with ``starmap_ros.core.viewpoint``,
``starmap_ros.core.keypoint_ids`` and ``starmap_ros.core.metrics``. Figures (``eval_report`` writes them as tables):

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

from starmap_ros.core.crop import CropTransform, crop_transform_for_box, warp_crop
from starmap_ros.core.decode import Keypoints, decode
from starmap_ros.core.geometry import rotation_error
from starmap_ros.core.keypoint_ids import Template, assign_keypoint_ids, load_templates, templates_from_json
from starmap_ros.core.metrics import pck_learned, pck_oracle, pck_table, rotation_metrics
from starmap_ros.core.viewpoint import METHODS, solve_viewpoint
from starmap_ros.runtime.model_spec import ModelSpec
from training.channel_errors import channel_error_summary, channel_samples
from training.dataset import load_rgb
from training.records import SampleRecord, read_records
from training.targets import TargetConfig, make_targets
from training.train import target_sigma

# Ablation variants: which output channels are replaced by the ground-truth target (paper Table 4).
VARIANT_CHANNELS: dict[str, tuple[int, ...]] = {
    "predicted": (),
    "gt_starmap": (0,),
    "gt_starmap_canview": (0, 1, 2, 3),
    "gt_starmap_depth": (0, 4),
    "gt_all": (0, 1, 2, 3, 4),
}
Predictor = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class EvalConfig:
    """threshold: starmap peak threshold; alpha: PCK fraction of the box size; batch_size: crops per call."""

    threshold: float = 0.05
    alpha: float = 0.1
    batch_size: int = 32
    flip_test: bool = False
    min_keypoints: int = 3
    crop_scale: float = 1.5
    sigma: float = 1.75  # ground-truth starmap Gaussian (output-grid px) of the ablation; use the training one

    def __post_init__(self) -> None:
        if not (0.0 <= self.threshold < 1.0 and 0.0 < self.alpha <= 1.0 and self.batch_size >= 1):
            raise ValueError(f"EvalConfig: need 0 <= threshold < 1, 0 < alpha <= 1, batch_size >= 1: {self}")


def onnx_predictor(path: str, threads: int) -> tuple[Predictor, ModelSpec, Any]:
    from starmap_ros.runtime.session import StarMapSession

    session = StarMapSession(path, threads=threads)
    return session.run, session.spec, session


def torch_predictor(path: str, threads: int) -> tuple[Predictor, ModelSpec, Any]:
    import torch

    from training.checkpoint import load_checkpoint, model_from_checkpoint
    from training.export import export_config

    torch.set_num_threads(threads)
    checkpoint = load_checkpoint(path)
    model = model_from_checkpoint(checkpoint)

    def run(batch: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(torch.from_numpy(np.ascontiguousarray(batch)))[-1].numpy()

    c = model.config
    spec = ModelSpec(c.input_size, c.output_size, config_json=json.dumps(export_config(checkpoint), default=str))
    return run, spec, model


def predict(predictor: Predictor, batch: np.ndarray, flip_test: bool) -> np.ndarray:
    """(N, 5, G, G) outputs of normalised crops (N, 3, S, S), optionally averaged with the mirrored crops'."""
    outputs = predictor(batch)
    if not flip_test:
        return outputs
    mirrored = predictor(np.ascontiguousarray(batch[..., ::-1]))[..., ::-1].copy()
    mirrored[:, 1] *= -1.0  # a mirrored object has its canonical x negated
    return 0.5 * (outputs + mirrored)


def template_order(record: SampleRecord, template: Template) -> tuple[np.ndarray, np.ndarray]:
    """The record's keypoints (image px, visibility) in the template's order; names it lacks are invisible."""
    arrays = record.arrays()
    index = {name: i for i, name in enumerate(record.keypoint_names)}
    xy = np.zeros((len(template.names), 2))
    visible = np.zeros(len(template.names), dtype=bool)
    for k, name in enumerate(template.names):
        if name in index:
            xy[k] = arrays["xy"][index[name]]
            visible[k] = arrays["visible"][index[name]]
    return xy, visible


def keypoint_counts(
    keypoints: Keypoints, record: SampleRecord, transform: CropTransform, template: Template | None, alpha: float
) -> dict[str, list[int] | None]:
    """PCK (correct, total) with learned ids (None without a template) and oracle ids for one object."""
    pred_xy = transform.grid_to_image(keypoints.grid_xy, keypoints.grid_shape[1])
    arrays = record.arrays()
    box = (record.box[3] - record.box[1], record.box[2] - record.box[0])
    oracle = pck_oracle(pred_xy, arrays["xy"], arrays["visible"], box, alpha)
    learned = None
    if template is not None:
        ids, _ = assign_keypoint_ids(keypoints.canview, template)
        gt_xy, gt_visible = template_order(record, template)
        learned = pck_learned(pred_xy, ids, keypoints.scores, gt_xy, gt_visible, box, alpha)
    return {"learned": None if learned is None else list(learned), "oracle": list(oracle)}


def rotation_errors(output: np.ndarray, gt_rotation: np.ndarray, config: EvalConfig) -> dict[str, float]:
    """Rotation error (radians, NaN = no solution) of each solver for one (5, G, G) output."""
    keypoints = decode(output, config.threshold)
    errors = {}
    for method in METHODS:
        solution = solve_viewpoint(keypoints, method=method, min_keypoints=config.min_keypoints)
        errors[method] = np.nan if solution is None else rotation_error(solution.rotation, gt_rotation)
    return errors


def evaluate_object(
    output: np.ndarray,
    target: np.ndarray,
    mask: np.ndarray,
    record: SampleRecord,
    transform: CropTransform,
    template: Template | None,
    config: EvalConfig,
) -> dict[str, Any]:
    """All figures of one object: errors per ablation variant and solver, and its PCK counts."""
    gt_rotation = record.rotation()
    errors = {}
    for variant, channels in VARIANT_CHANNELS.items():
        mixed = output.copy()
        if channels:
            mixed[list(channels)] = target[list(channels)]
        for method, error in rotation_errors(mixed, gt_rotation, config).items():
            errors[f"{variant}/{method}"] = None if np.isnan(error) else float(error)
    counts = keypoint_counts(decode(output, config.threshold), record, transform, template, config.alpha)
    return {
        "category": record.category,
        "image": record.image_path,
        "errors": errors,
        "pck": counts,
        "channels": channel_samples(output, target, mask),
        "viewpoint_valid": bool(record.extra.get("viewpoint_annotated", True)),
    }


def prepare(
    record: SampleRecord, root: str, spec: ModelSpec, config: EvalConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, CropTransform]:
    """The node's crop (S, S, 3) uint8 RGB, the ground-truth target and mask (5, G, G) and the crop transform."""
    path = record.image_path if os.path.isabs(record.image_path) else os.path.join(root, record.image_path)
    image = load_rgb(path)
    transform = crop_transform_for_box(record.box, spec.input_size, config.crop_scale, image_shape=image.shape)
    arrays = record.arrays()
    target_config = TargetConfig(spec.input_size, spec.output_size, config.sigma, config.crop_scale)
    target, mask = make_targets(
        arrays["xy"], arrays["visible"], arrays["canonical"], arrays["depth_px"], transform, target_config,
        depth_valid=bool(record.extra.get("viewpoint_annotated", True)),
    )
    return warp_crop(image, transform), target, mask, transform


def evaluate_records(
    predictor: Predictor,
    spec: ModelSpec,
    records: list[SampleRecord],
    root: str,
    templates: dict[str, Template],
    config: EvalConfig,
    progress: bool = True,
) -> list[dict]:
    """Per-object results of ``records``, ``config.batch_size`` crops per inference call."""
    from tqdm import tqdm

    results = []
    for begin in tqdm(range(0, len(records), config.batch_size), disable=not progress, desc="evaluate"):
        chunk = records[begin : begin + config.batch_size]
        prepared = [prepare(r, root, spec, config) for r in chunk]
        batch = spec.normalize(np.stack([p[0] for p in prepared]))
        outputs = predict(predictor, batch, config.flip_test)
        for record, output, (_, target, mask, transform) in zip(chunk, outputs, prepared):
            template = templates.get(record.category)
            results.append(evaluate_object(output, target, mask, record, transform, template, config))
    return results


def _category_mean(per_category: dict[str, dict[str, float]]) -> dict[str, float]:
    keys = ("med_err_deg", "acc_pi6", "acc_pi18", "med_err_deg_paper")
    means = {}
    for k in keys:
        values = [m[k] for m in per_category.values() if np.isfinite(m[k])]
        means[k] = float(np.mean(values)) if values else float("nan")
    return means


def rotation_summary(objects: list[dict], key: str) -> dict[str, dict[str, float]]:
    """Rotation metrics of one variant/solver per category, pooled ("overall") and category-averaged ("mean")."""
    valid = [o for o in objects if o["viewpoint_valid"]]
    errors = np.array([np.nan if o["errors"][key] is None else o["errors"][key] for o in valid], dtype=float)
    categories = np.array([o["category"] for o in valid])
    per_category = {c: rotation_metrics(errors[categories == c]) for c in sorted(set(categories.tolist()))}
    return {**per_category, "mean": _category_mean(per_category), "overall": rotation_metrics(errors)}


def pck_summary(objects: list[dict]) -> dict[str, dict[str, float]]:
    """PCK per category and their mean, learned and oracle ids (categories without a template: no learned)."""
    tables = {}
    for protocol in ("learned", "oracle"):
        counts: dict[str, list[int]] = {}
        for o in objects:
            c = o["pck"][protocol]
            if c is not None:
                total = counts.setdefault(o["category"], [0, 0])
                total[0] += c[0]
                total[1] += c[1]
        tables[protocol] = pck_table({k: tuple(v) for k, v in counts.items()})
    return tables


def summarize(objects: list[dict]) -> dict[str, Any]:
    keys = [f"{variant}/{method}" for variant in VARIANT_CHANNELS for method in METHODS]
    return {
        "n": len(objects),
        "categories": sorted({o["category"] for o in objects}),
        "rotation": {key: rotation_summary(objects, key) for key in keys},
        "pck": pck_summary(objects),
        "channels": channel_error_summary(objects),
    }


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
    p.add_argument("--max-objects", type=int, default=None, help="evaluate only the first N objects per split")
    p.add_argument("--latency-runs", type=int, default=30, help="batch-1 timing runs (0: skip)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return p


def main(argv: list[str] | None = None) -> dict[str, Any]:
    from training.eval_report import write_report

    args = build_parser().parse_args(argv)
    make = onnx_predictor if args.model else torch_predictor
    predictor, spec, _ = make(args.model or args.checkpoint, args.threads)
    trained_sigma = spec.config().get("train_config", {}).get("sigma")
    config = EvalConfig(
        threshold=args.threshold,
        alpha=args.alpha,
        batch_size=args.batch_size,
        flip_test=args.flip_test,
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
    objects_by_split = {}
    for split in args.split:
        path = os.path.join(args.data, f"{split}.jsonl")
        if not os.path.isfile(path):
            print(f"evaluate: no {path}; split {split!r} skipped")
            continue
        records = read_records(path)[: args.max_objects]
        start = time.perf_counter()
        objects = evaluate_records(predictor, spec, records, args.data, templates, config, not args.no_progress)
        report["splits"][split] = {**summarize(objects), "seconds": time.perf_counter() - start}
        objects_by_split[split] = objects
    if not report["splits"]:
        raise SystemExit(f"evaluate: none of the splits {args.split} exist in {args.data}")
    if args.latency_runs > 0:
        report["latency"] = measure_latency(predictor, spec, args.latency_runs)
        report["latency"]["threads"] = args.threads
    write_report(report, objects_by_split, args.out)
    print(json.dumps({split: s["rotation"]["predicted/depth"]["overall"] for split, s in report["splits"].items()}))
    return report


if __name__ == "__main__":
    main()
