"""``starmap-bag tune``: sweep decoder parameters against a bag's ground truth, the network run only once.

The bag's frames are paired and cropped exactly as ``run`` does; the model runs once per crop and its outputs
(N, 5, G, G) are kept in memory (or in an .npz cache file that a later sweep reuses). Each combination of
parameter values then only re-decodes the cached outputs (``StarMapPipeline.process_outputs``) and is scored
with ``evaluate``, so a sweep of K values costs one network pass plus K cheap decodes (``timing`` reports
both). Tunable: the parameters that act after the network (``TUNABLE``); crop parameters would need new crops.

Values: ``name=start:stop:step`` (stop included) or ``name=v1,v2,...``. Several ``--param`` make a grid. The
best combination maximises (or, for med_err_deg / failure_rate, minimises) the chosen metric; ties go to the
first in grid order (smallest values). ``keypoint_id_max_distance`` 0 and ``max_peaks`` 0 mean "no limit", as
in the node's parameters.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from starmap_ros.bag import evaluate as ev
from starmap_ros.bag.frames import FrameAccounting, choose_inputs, iter_frames
from starmap_ros.bag.params import ParamsError, default_params_path, load_settings, write_tuned_params
from starmap_ros.bag.reader import BagReader
from starmap_ros.bag.run import RunOptions, open_session
from starmap_ros.bag.storage import BagError
from starmap_ros.bag.writer import atomic_directory
from starmap_ros.core.boxes import Boxes
from starmap_ros.core.crop import CropTransform
from starmap_ros.core.intrinsics import PinholeIntrinsics
from starmap_ros.core.perspective import PerspectiveCropTransform
from starmap_ros.starmap import StarMap

TUNABLE = {"peak_threshold": float, "keypoint_id_max_distance": float, "min_keypoints": int, "max_peaks": int,
           "depth_weight": float, "refine_max_deg": float}
MAX_COMBINATIONS = 5000
TUNED_YAML = "starmap_tuned.yaml"


@dataclass(frozen=True)
class CachedFrame:
    """Network outputs of one frame: outputs (N, 5, G, G) float32 for the N kept boxes, their crops, the kept
    boxes and their indices among the frame's boxes, and every box with the reasons of the rejected ones."""

    stamp_ns: int
    outputs: np.ndarray
    transforms: list
    kept: Boxes
    kept_indices: np.ndarray
    boxes: Boxes
    rejected: dict


def parse_param(text: str) -> tuple[str, list]:
    """``name=start:stop:step`` or ``name=v1,v2`` -> (name, values); ValueError names the problem."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or name not in TUNABLE:
        raise ValueError(f"--param {text!r}: expected NAME=START:STOP:STEP or NAME=V1,V2 with NAME one of "
                         f"{sorted(TUNABLE)}")
    kind = TUNABLE[name]
    try:
        if ":" in spec:
            start, stop, step = (float(v) for v in spec.split(":"))
            if not step > 0 or stop < start:
                raise ValueError("need STEP > 0 and STOP >= START")
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            values = [start + i * step for i in range(count)]
        else:
            values = [float(v) for v in spec.split(",") if v.strip()]
    except ValueError as error:
        raise ValueError(f"--param {text!r}: {error}") from error
    if kind is int:
        if any(abs(v - round(v)) > 1e-9 for v in values):
            raise ValueError(f"--param {text!r}: {name} takes integers")
        values = sorted({int(round(v)) for v in values})
    else:
        values = sorted({round(v, 10) for v in values})
    if not values:
        raise ValueError(f"--param {text!r}: no values")
    return name, values


def config_for(base, values: dict):
    """The DecodeConfig of ``base`` with node-parameter ``values`` (0 = no limit where documented)."""
    changes = dict(values)
    if "keypoint_id_max_distance" in changes:
        changes["keypoint_id_max_distance"] = changes["keypoint_id_max_distance"] or None
    if "max_peaks" in changes:
        changes["max_peaks"] = changes["max_peaks"] or None
    return base.with_changes(**changes)


def compute_outputs(reader, inputs, settings, pipeline, session, options: RunOptions):
    """Run the network once over the bag's frames; returns (cached frames, accounting)."""
    accounting = FrameAccounting()
    config = settings.decode_config()
    cached = []
    grid = session.output_size
    for frame in iter_frames(reader, inputs, settings, accounting, options.allow_truncated, options.progress,
                             options.live_sync):
        try:
            prepared = pipeline.prepare_crops(frame.image, frame.boxes, config, intrinsics=frame.intrinsics)
            outputs = session.run(prepared.batch) if len(prepared.transforms) else \
                np.zeros((0, 5, grid, grid), np.float32)
        except Exception as error:  # counted like run's decode errors
            accounting.skip(f"decode_error:{type(error).__name__}", f"image {frame.index}: {error}")
            continue
        if frame.boxes is not None and len(frame.boxes) == 0:
            accounting.skip("no_detections")
        else:
            accounting.processed += 1
        cached.append(CachedFrame(frame.stamp_ns, outputs, prepared.transforms, prepared.kept,
                                  prepared.kept_indices, prepared.boxes, dict(prepared.rejected)))
    return cached, accounting


def predictions_for(cached: list[CachedFrame], pipeline, config) -> dict:
    """Re-decode every cached frame with ``config``: {(stamp_ns, detection index): PredictedObject}."""
    predictions = {}
    empty = np.zeros((0, 2))
    for frame in cached:
        if len(frame.transforms):
            objects = pipeline.process_outputs(frame.outputs, frame.transforms, frame.kept,
                                               frame.kept_indices, config)
            for obj in objects:
                predictions[(frame.stamp_ns, obj.detection_index)] = ev.predicted_from_result(frame.stamp_ns,
                                                                                               obj)
        for index in frame.rejected:
            class_id = frame.boxes.class_ids[index]
            predictions[(frame.stamp_ns, index)] = ev.PredictedObject(
                frame.stamp_ns, index, pipeline.category_of(class_id), None, empty, np.zeros(0, np.int64),
                np.zeros(0), np.array(frame.boxes.xyxy[index]))
    return predictions


def sweep(cached, pipeline, base_config, grid: dict[str, list], ground_truth: dict, metric: str,
          progress: bool = True) -> dict:
    """Score every combination of ``grid``; returns {"rows", "best", "metric", ...} (see ``tune_bag``)."""
    key, higher = ev.METRICS[metric]
    names = list(grid)
    combos = list(itertools.product(*(grid[n] for n in names)))
    rows, best = [], None
    bar = _bar(len(combos), progress)
    start = time.perf_counter()
    for combo in combos:
        values = dict(zip(names, combo))
        result = ev.evaluate(predictions_for(cached, pipeline, config_for(base_config, values)), ground_truth)
        row = {"values": values, "metrics": {**result["all"], "mean": result["mean"]}}
        rows.append(row)
        score = row["metrics"][key]
        if np.isfinite(score) and (best is None or (score > best[0] if higher else score < best[0])):
            best = (score, row)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    elapsed = time.perf_counter() - start
    if best is None:
        raise BagError(f"metric {metric} is undefined for every combination (no ground truth matched the "
                       "predictions?): check --gt and the topics")
    return {"metric": metric, "higher_is_better": higher, "params": names, "rows": rows,
            "best": {"values": best[1]["values"], "metrics": best[1]["metrics"]},
            "sweep_s": elapsed, "decode_s_per_value": elapsed / len(combos)}


def _bar(total: int, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit="value", desc="sweep", leave=False)


def _transform_record(transform) -> list:
    """A crop as JSON: [cx, cy, side, size, rotation] (affine), plus the intrinsics for a perspective crop
    ([fx, fy, cx, cy, distortion, image_size]) so that the re-decode applies the same R_v."""
    record = [transform.center[0], transform.center[1], transform.side, transform.size, transform.rotation]
    camera = getattr(transform, "intrinsics", None)
    if camera is not None:
        record.append([camera.fx, camera.fy, camera.cx, camera.cy, list(camera.distortion),
                       list(camera.image_size) if camera.image_size else None])
    return record


def _transform_from_record(record):
    cx, cy, side, size, rotation = record[:5]
    if len(record) == 5:
        return CropTransform((cx, cy), side, int(size), rotation)
    fx, fy, px, py, distortion, image_size = record[5]
    camera = PinholeIntrinsics(fx, fy, px, py, tuple(distortion), tuple(image_size) if image_size else None)
    return PerspectiveCropTransform(camera, (cx, cy), side, int(size), rotation)


def save_cache(path, cached: list[CachedFrame], fingerprint: dict) -> None:
    """Write cached outputs to an .npz file (with what they were computed from)."""
    arrays = {"fingerprint": np.array(json.dumps(fingerprint, sort_keys=True))}
    for i, f in enumerate(cached):
        arrays[f"f{i}_outputs"] = f.outputs
        arrays[f"f{i}_meta"] = np.array(json.dumps({
            "stamp_ns": f.stamp_ns, "kept_indices": np.asarray(f.kept_indices).tolist(),
            "transforms": [_transform_record(t) for t in f.transforms],
            "boxes": np.asarray(f.boxes.xyxy).tolist(), "scores": np.asarray(f.boxes.scores).tolist(),
            "class_ids": list(f.boxes.class_ids), "rejected": {str(k): v for k, v in f.rejected.items()}}))
    np.savez_compressed(path, **arrays)


def load_cache(path, fingerprint: dict) -> list[CachedFrame] | None:
    """Cached frames of an .npz from ``save_cache``, or None when it was computed from something else."""
    with np.load(path) as data:
        if json.loads(str(data["fingerprint"])) != json.loads(json.dumps(fingerprint, sort_keys=True)):
            return None
        cached, i = [], 0
        while f"f{i}_meta" in data:
            meta = json.loads(str(data[f"f{i}_meta"]))
            boxes = Boxes(np.array(meta["boxes"]).reshape(-1, 4), meta["scores"], meta["class_ids"])
            kept_indices = np.array(meta["kept_indices"], dtype=np.int64)
            transforms = [_transform_from_record(record) for record in meta["transforms"]]
            cached.append(CachedFrame(int(meta["stamp_ns"]), data[f"f{i}_outputs"], transforms,
                                      boxes.subset(kept_indices), kept_indices, boxes,
                                      {int(k): v for k, v in meta["rejected"].items()}))
            i += 1
    return cached


def checked_grid(param_specs: list[str], metric: str, settings, base) -> dict:
    """The sweep grid {parameter: values} of ``--param`` specs, every combination checked against the node's
    parameter limits before the long part starts (ValueError naming the flag otherwise)."""
    if metric not in ev.METRICS:
        raise ValueError(f"--metric must be one of {sorted(ev.METRICS)}, got {metric!r}")
    grid = dict(parse_param(spec) for spec in param_specs)
    combinations = math.prod(len(v) for v in grid.values())
    if not grid or combinations > MAX_COMBINATIONS:
        raise ValueError(f"give 1 to {MAX_COMBINATIONS} combinations with --param (got {combinations})")
    for combo in itertools.product(*grid.values()):
        values = dict(zip(grid, combo))
        try:
            settings.with_values({k: TUNABLE[k](v) for k, v in values.items()})
        except ValueError as error:
            raise ValueError(f"--param: {error}") from error
        config_for(base, values)
    return grid


def bag_network_outputs(bag, settings, base, session, pipeline, options: RunOptions, cache=None):
    """(cached outputs per frame, frame accounting or None when the cache was reused, chosen inputs): the
    network runs once per bag; ``cache`` (a path) is reused when its fingerprint matches."""
    with BagReader(bag) as reader:
        inputs = choose_inputs(reader, settings, options.image_topic, options.detections_topic,
                               options.camera_info_topic)
        fingerprint = {"bag": str(Path(bag).resolve()), "model": str(Path(session.path).resolve()),
                       "crop_scale": base.crop_scale, "min_box_size": base.min_box_size,
                       "max_detections": base.max_detections, "inputs": inputs.topics(),
                       "live_sync": options.live_sync, "assumed_hfov_deg": settings.assumed_hfov_deg,
                       "flip_test": settings.flip_test}
        cached = load_cache(cache, fingerprint) if cache and Path(cache).is_file() else None
        accounting = None
        if cached is None:
            cached, accounting = compute_outputs(reader, inputs, settings, pipeline, session, options)
            if cache:
                save_cache(cache, cached, fingerprint)
    return cached, accounting, inputs


def tune_bag(bag, gt_bag, param_specs: list[str], metric: str, out, params=None,
             options: RunOptions | None = None, gt_topics: dict | None = None, cache=None,
             plots: bool = True) -> dict:
    """Sweep, write OUT/{tune.json, tune.md, tune_<param>.png, starmap_tuned.yaml}; returns the sweep."""
    from starmap_ros.bag import report

    options = options or RunOptions()
    template = Path(params) if params else default_params_path()
    if template is None:
        raise ParamsError("no parameter file to base the tuned one on: pass --params config/starmap.yaml")
    settings = load_settings(template)
    base = settings.decode_config()
    grid = checked_grid(param_specs, metric, settings, base)
    if plots:
        report.pyplot()
    session = open_session(settings, options)
    pipeline = StarMap.from_runner(session, base, settings.class_name_map).pipeline  # re-decodes cached outputs
    ground_truth, used = ev.load_ground_truth(gt_bag, class_names=settings.class_name_map, **(gt_topics or {}))
    start = time.perf_counter()
    cached, accounting, inputs = bag_network_outputs(bag, settings, base, session, pipeline, options, cache)
    network_s = time.perf_counter() - start
    result = sweep(cached, pipeline, base, grid, ground_truth, metric, options.progress)
    timing = {"network_s": network_s, "crops": sum(len(f.transforms) for f in cached),
              "sweep_s": result.pop("sweep_s"), "decode_s_per_value": result.pop("decode_s_per_value")}
    result.update({"bag": str(bag), "gt_bag": str(gt_bag), "ground_truth_topics": used, "timing": timing,
                   "inputs": {"image_topic": inputs.image_topic, "detections_topic": inputs.detections_topic},
                   "frames": None if accounting is None else accounting.as_dict(),
                   "cache_reused": accounting is None})
    with atomic_directory(out, overwrite=options.overwrite) as partial:
        write_tuned_params(template, result["best"]["values"], partial / TUNED_YAML)
        report.write_json(result, partial / "tune.json")
        (partial / "tune.md").write_text(report.tune_markdown(result), encoding="utf-8")
        if plots:
            for name in grid:
                report.plot_sweep(result, name, partial / f"tune_{name}.png")
    return result


def format_sweep(result: dict, out) -> str:
    """Terminal lines: the metric per value of a one-parameter sweep (or the best rows), best marked."""
    metric = result["metric"]
    best = result["best"]["values"]
    lines = [f"{'  '.join(result['params'])}  {metric}"]
    for row in result["rows"]:
        mark = "  <- best" if row["values"] == best else ""
        value = row["metrics"][ev.METRICS[metric][0]]
        lines.append("  ".join(f"{row['values'][p]:g}" for p in result["params"]) + f"  {value:.4g}{mark}")
    t = result["timing"]
    lines.append(f"network pass {t['network_s']:.2f} s ({t['crops']} crops"
                 + (", from cache" if result["cache_reused"] else "") + f"); {len(result['rows'])} decodes "
                 f"{t['sweep_s']:.2f} s ({1e3 * t['decode_s_per_value']:.1f} ms each)")
    lines.append(f"best: {', '.join(f'{k}={v:g}' for k, v in best.items())}; wrote {Path(out) / TUNED_YAML}")
    return "\n".join(lines)
