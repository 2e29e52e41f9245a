"""A grid of the depth solver's refinement settings on held-out renders (``python -m training.solver_grid``).

The network runs once over each split (the node's crops, ``training.eval_objects.prepare_record``); every
(depth_weight, refine_max_deg) of the grid then decodes and solves the same outputs
(``StarMapPipeline.process_outputs`` with that ``DecodeConfig``), so the grid costs little more than one
evaluation. This is how ``core.depth_refine``'s defaults are chosen: on make confidence's fit renders (seen
categories: seed 12; novel: seed 13), never on the test, novel or real-mesh splits the model card reports.

Figures per setting and split: symmetry-aware Acc@pi/6, Acc@pi/18 and MedErr (degrees; an object without an
estimate counts as error pi). ``choose_setting``: among the settings no worse than the closed-form fit
(depth_weight 1) on the novel split by either Acc@pi/6 or MedErr (the refinement must not cost categories the
network never saw), the best seen Acc@pi/18; ties to the lower seen MedErr, then the smaller refine_max_deg. Written to
``--out``: ``grid.md``, ``grid.json`` and ``grid.png`` (seen Acc@pi/18 and novel Acc@pi/6 against depth_weight).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from starmap_ros.core.boxes import Boxes
from starmap_ros.core.keypoint_ids import load_templates
from starmap_ros.core.symmetry import Symmetry, symmetry_aware_error
from starmap_ros.core.tables import markdown_table
from starmap_ros.runtime.pipeline import DecodeConfig, StarMapPipeline
from training.eval_objects import EvalConfig, evaluation_pipeline, prepare_record
from training.records import read_records

CLOSED_FORM = (1.0, 0.0)  # (depth_weight, refine_max_deg) of the paper's closed-form fit


@dataclass(frozen=True)
class CachedSplit:
    """One split's network outputs (N, 5, G, G) with the crops, boxes and ground truth of the N cropped records
    (rotations in the real camera's optical frame) and how many records had no crop (failures)."""

    name: str
    outputs: np.ndarray
    transforms: list
    boxes: Boxes
    truths: list
    symmetries: list
    uncropped: int


def cache_split(pipeline: StarMapPipeline, data: str, split: str, config: EvalConfig, max_objects: int | None,
                progress: bool = True) -> CachedSplit:
    """Run the network once over ``data/<split>.jsonl`` (its first ``max_objects`` records)."""
    from tqdm import tqdm

    from starmap_ros.core.geometry import view_to_optical

    records = read_records(os.path.join(data, f"{split}.jsonl"))[:max_objects]
    outputs, transforms, xyxy, categories, truths, symmetries, uncropped = [], [], [], [], [], [], 0
    for begin in tqdm(range(0, len(records), config.batch_size), disable=not progress, desc=f"network {split}"):
        prepared = [prepare_record(pipeline, r, data, config) for r in records[begin: begin + config.batch_size]]
        cropped = [p for p in prepared if p.has_crop]
        uncropped += len(prepared) - len(cropped)
        if cropped:
            outputs.append(np.asarray(pipeline.runner.run(np.concatenate([p.crops.batch for p in cropped]))))
        for p in cropped:
            transforms.append(p.crops.transforms[0])
            xyxy.append(p.crops.kept.xyxy[0])
            categories.append(p.record.category)
            truths.append(view_to_optical(p.record.camera_rotation()))
            symmetries.append(Symmetry.from_text(p.record.extra.get("view_symmetry", "none")))
    boxes = Boxes(np.asarray(xyxy).reshape(-1, 4), np.ones(len(xyxy)), tuple(categories))
    size = pipeline.spec.output_size
    stacked = np.concatenate(outputs) if outputs else np.zeros((0, 5, size, size), np.float32)
    return CachedSplit(f"{os.path.basename(os.path.normpath(data))}/{split}", stacked,
                       transforms, boxes, truths, symmetries, uncropped)


def split_errors(pipeline: StarMapPipeline, cached: CachedSplit, decode: DecodeConfig) -> np.ndarray:
    """Symmetry-aware rotation errors (radians), one per record (pi without an estimate or a crop)."""
    objects = pipeline.process_outputs(cached.outputs, cached.transforms, cached.boxes, config=decode)
    errors = [np.pi if o.rotation_optical is None else symmetry_aware_error(o.rotation_optical, truth, symmetry)
              for o, truth, symmetry in zip(objects, cached.truths, cached.symmetries)]
    return np.asarray(errors + [np.pi] * cached.uncropped)


def error_figures(errors: np.ndarray) -> dict:
    """Acc@pi/6, Acc@pi/18 and MedErr (degrees) of rotation errors in radians."""
    return {"acc_pi6": float(np.mean(errors < np.pi / 6)), "acc_pi18": float(np.mean(errors < np.pi / 18)),
            "med_err_deg": float(np.degrees(np.median(errors))), "n": int(len(errors))}


def run_grid(pipeline: StarMapPipeline, seen: CachedSplit, novel: CachedSplit, weights, max_degs,
             base: DecodeConfig) -> list[dict]:
    """One row per setting (the closed-form fit first, then each depth_weight x max_deg with weight < 1)."""
    settings = [CLOSED_FORM] + [(w, d) for w, d in itertools.product(weights, max_degs) if w < 1.0 and d > 0]
    rows = []
    for weight, max_deg in settings:
        decode = base.with_changes(depth_weight=weight, refine_max_deg=max_deg)
        rows.append({"depth_weight": weight, "refine_max_deg": max_deg,
                     "seen": error_figures(split_errors(pipeline, seen, decode)),
                     "novel": error_figures(split_errors(pipeline, novel, decode))})
    return rows


def choose_setting(rows: list[dict]) -> dict:
    """The module docstring's rule: novel Acc@pi/6 and MedErr no worse than the closed-form fit's (``rows[0]``),
    then the best seen Acc@pi/18, ties to the lower seen MedErr, then the smaller refine_max_deg."""
    floor = rows[0]["novel"]
    allowed = [r for r in rows if r["novel"]["acc_pi6"] >= floor["acc_pi6"] - 1e-12
               and r["novel"]["med_err_deg"] <= floor["med_err_deg"] + 1e-9]
    return min(allowed, key=lambda r: (-r["seen"]["acc_pi18"], r["seen"]["med_err_deg"], r["refine_max_deg"]))


def grid_markdown(rows: list[dict], chosen: dict, seen: str, novel: str) -> str:
    header = ["depth_weight", "refine_max_deg", "seen Acc@pi/6", "seen Acc@pi/18", "seen MedErr",
              "novel Acc@pi/6", "novel Acc@pi/18", "novel MedErr", ""]
    body = [[f"{r['depth_weight']:g}", f"{r['refine_max_deg']:g}",
             *(f"{r[s][k]:.3f}" if k != "med_err_deg" else f"{r[s][k]:.1f}"
               for s in ("seen", "novel") for k in ("acc_pi6", "acc_pi18", "med_err_deg")),
             "chosen" if r is chosen else ("closed form" if r is rows[0] else "")] for r in rows]
    return (f"# Depth-solver refinement grid\n\nSeen: `{seen}` ({rows[0]['seen']['n']} objects); novel: `{novel}` "
            f"({rows[0]['novel']['n']} objects). Symmetry-aware errors; MedErr in degrees. Rule: novel Acc@pi/6 "
            "and MedErr no worse than the closed-form fit's, then the best seen Acc@pi/18 "
            "(training/solver_grid.py).\n\n"
            + "\n".join(markdown_table(header, body)) + "\n")


def plot_grid(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for max_deg in sorted({r["refine_max_deg"] for r in rows[1:]}):
        line = sorted([rows[0]] + [r for r in rows[1:] if r["refine_max_deg"] == max_deg],
                      key=lambda r: r["depth_weight"])
        weights = [r["depth_weight"] for r in line]
        axes[0].plot(weights, [r["seen"]["acc_pi18"] for r in line], marker="o", label=f"max {max_deg:g} deg")
        axes[1].plot(weights, [r["novel"]["acc_pi6"] for r in line], marker="o", label=f"max {max_deg:g} deg")
    for ax, title in zip(axes, ("seen categories: Acc@pi/18", "novel categories: Acc@pi/6")):
        ax.set_xlabel("depth_weight (1 = closed-form fit)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _data_split(text: str) -> tuple[str, str]:
    data, sep, split = text.rpartition(":")
    if not sep or not data or not split:
        raise argparse.ArgumentTypeError(f"expected DATA_DIR:SPLIT, got {text!r}")
    return data, split


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",")]
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from error


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.solver_grid", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True, help="ONNX model")
    p.add_argument("--seen", type=_data_split, required=True, help="held-out renders of seen categories, DIR:SPLIT")
    p.add_argument("--novel", type=_data_split, required=True, help="held-out renders of novel categories, DIR:SPLIT")
    p.add_argument("--out", type=Path, required=True, help="folder for grid.md, grid.json, grid.png")
    p.add_argument("--depth-weights", type=_floats, default=[0.5, 0.3, 0.2, 0.15, 0.1],
                   help="depth_weight values below 1 (the closed-form fit, weight 1, is always the first row)")
    p.add_argument("--max-degs", type=_floats, default=[10.0, 15.0, 20.0, 25.0, 30.0, 180.0],
                   help="refine_max_deg values, degrees")
    p.add_argument("--max-objects", type=int, default=None, help="only the first N records of each split")
    p.add_argument("--threads", type=int, default=2, help="inference threads")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    return p


def main(argv: list[str] | None = None) -> dict:
    from training.evaluate import PredictorRunner, onnx_predictor

    args = build_parser().parse_args(argv)
    for data, split in (args.seen, args.novel):
        if not os.path.isfile(os.path.join(data, f"{split}.jsonl")):
            raise SystemExit(f"solver_grid: no {data}/{split}.jsonl (make confidence-data renders the fit data)")
    if any(not 0 < w < 1 for w in args.depth_weights) or any(not 0 < d <= 180 for d in args.max_degs):
        raise SystemExit("solver_grid: --depth-weights must lie in (0, 1) and --max-degs in (0, 180]")
    predictor, spec, _ = onnx_predictor(args.model, args.threads)
    config = EvalConfig()
    # the templates name keypoints only; rotations do not depend on them
    pipeline = evaluation_pipeline(PredictorRunner(spec, predictor),
                                   load_templates(os.path.join(args.seen[0], "templates.json")), config)
    cached = [cache_split(pipeline, data, split, config, args.max_objects, not args.no_progress)
              for data, split in (args.seen, args.novel)]
    rows = run_grid(pipeline, cached[0], cached[1], args.depth_weights, args.max_degs, config.decode_config())
    chosen = choose_setting(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    result = {"model": args.model, "seen": cached[0].name, "novel": cached[1].name, "rows": rows, "chosen": chosen}
    (args.out / "grid.json").write_text(json.dumps(result, indent=1))
    (args.out / "grid.md").write_text(grid_markdown(rows, chosen, cached[0].name, cached[1].name))
    plot_grid(rows, args.out / "grid.png")
    print(f"chosen: depth_weight {chosen['depth_weight']:g}, refine_max_deg {chosen['refine_max_deg']:g} "
          f"(seen Acc@pi/18 {chosen['seen']['acc_pi18']:.3f} vs {rows[0]['seen']['acc_pi18']:.3f} closed form)")
    return result


if __name__ == "__main__":
    sys.exit(main() and 0)
