"""Decode + viewpoint solve + keypoint ids per object, as a share of the model's time per crop.

The outputs decoded are synthetic (5, G, G) maps of what a trained network emits for one object
(``synthetic_output``): Gaussian starmap peaks at the projections of the bench template's keypoints under a
random viewpoint, canview and depth values at the peaks, and low background noise. The timed call is
``StarMapPipeline.process_outputs`` (peak finding, lifting, grid -> image pixels, template ids, the
similarity solve and its refinement, the optical-frame quaternion: everything after the model), per object, for
frames of 1 and 8 objects; the parts are timed alone as well, the solve also as the closed-form fit alone.
"""

from __future__ import annotations

import numpy as np

from bench.models import BENCH_CATEGORY, BENCH_KEYPOINTS, bench_templates
from bench.timing import measure_interleaved, scaled, summarize
from starmap_ros.core.boxes import Boxes
from starmap_ros.core.crop import crop_transform_for_box
from starmap_ros.core.decode import decode
from starmap_ros.core.geometry import rotation_from_viewpoint
from starmap_ros.core.keypoint_ids import assign_keypoint_ids, templates_from_json
from starmap_ros.core.viewpoint import solve_viewpoint
from starmap_ros.runtime.model_spec import ModelSpec
from starmap_ros.runtime.pipeline import DecodeConfig, StarMapPipeline


def synthetic_output(
    grid: int, rng: np.random.Generator, sigma: float = 1.0, noise: float = 0.02
) -> np.ndarray:
    """float32 (5, grid, grid): the bench template's keypoints under a random viewpoint, as a network would
    output them (peaks of height ~1 on a noisy background below the 0.05 threshold)."""
    rotation = rotation_from_viewpoint(
        rng.uniform(0, 2 * np.pi), rng.uniform(-0.2, 0.6), rng.uniform(-0.2, 0.2)
    )
    points = 0.55 * BENCH_KEYPOINTS @ rotation.T + np.array([0.5, 0.5, 0.0])
    out = np.zeros((5, grid, grid), dtype=np.float32)
    out[0] = rng.uniform(0, noise, (grid, grid))
    out[1:] = rng.normal(0, 0.1, (4, grid, grid))
    yy, xx = np.mgrid[0:grid, 0:grid]
    for q, p in zip(BENCH_KEYPOINTS, points):
        col, row = p[0] * grid, grid - p[1] * grid
        out[0] = np.maximum(out[0], np.exp(-((xx - col) ** 2 + (yy - row) ** 2) / (2 * sigma**2)))
        r, c = int(round(row)), int(round(col))
        if 0 <= r < grid and 0 <= c < grid:
            out[1:4, r, c] = q
            out[4, r, c] = p[2]
    return out


class _SpecOnly:
    """A model runner with a spec but no model: ``process_outputs`` never calls ``run``."""

    def __init__(self, spec: ModelSpec):
        self.spec = spec

    def run(self, batch):  # pragma: no cover - process_outputs does not run the model
        raise RuntimeError("the decode benchmark never runs a model")


def _frame(grid: int, objects: int, seed: int):
    rng = np.random.default_rng(seed)
    outputs = np.stack([synthetic_output(grid, rng) for _ in range(objects)])
    corners = rng.uniform([0, 0], [500, 340], (objects, 2))
    xyxy = np.hstack([corners, corners + rng.uniform(60, 140, (objects, 2))])
    boxes = Boxes(xyxy, np.full(objects, 0.9), (BENCH_CATEGORY,) * objects)
    transforms = [crop_transform_for_box(b, 4 * grid, 1.5, (480, 640)) for b in xyxy]
    return outputs, boxes, transforms


def measure_decode_cost(
    grid: int, repeats: int, objects=(1, 8), seed: int = 0, config: DecodeConfig | None = None
) -> dict:
    """Milliseconds per object of ``process_outputs`` for frames of each size in ``objects``, plus the
    parts alone (decode, ids, solve) on one object; keypoints per object found."""
    cfg = config or DecodeConfig()
    spec = ModelSpec.for_model(4 * grid, grid, templates=bench_templates())
    pipeline = StarMapPipeline(_SpecOnly(spec), cfg)
    template = templates_from_json(spec.templates())[BENCH_CATEGORY]
    frames = {n: _frame(grid, n, seed + n) for n in objects}
    one = frames[min(objects)][0][0]
    keypoints = decode(one, cfg.peak_threshold, cfg.max_peaks)
    cases = {
        f"pipeline_{n}": (lambda f=frames[n]: pipeline.process_outputs(f[0], f[2], f[1], config=cfg))
        for n in objects
    }
    cases["decode"] = lambda: decode(one, cfg.peak_threshold, cfg.max_peaks)
    cases["ids"] = lambda: assign_keypoint_ids(keypoints.canview, template, cfg.keypoint_id_max_distance)
    cases["solve"] = lambda: solve_viewpoint(keypoints, cfg.solver, cfg.min_keypoints, cfg.depth_weight,
                                             cfg.refine_max_deg)
    # the closed-form fit alone (depth_weight 1): what the depth solver's refinement adds
    cases["solve_closed_form"] = lambda: solve_viewpoint(keypoints, cfg.solver, cfg.min_keypoints, 1.0)
    times = measure_interleaved(cases, repeats, warmup=2)
    per_object = {n: scaled(summarize(times[f"pipeline_{n}"]), 1.0 / n) for n in objects}
    parts = {name: summarize(times[name]) for name in ("decode", "ids", "solve", "solve_closed_form")}
    results = pipeline.process_outputs(*[frames[max(objects)][i] for i in (0, 2, 1)], config=cfg)
    return {
        "grid": int(grid),
        "solver": cfg.solver,
        "peak_threshold": cfg.peak_threshold,
        "keypoints_per_object": float(np.mean([r.num_keypoints for r in results])),
        "estimates": int(sum(r.has_estimate for r in results)),
        "objects": int(max(objects)),
        "per_object_ms": {int(n): s for n, s in per_object.items()},
        "parts_ms": parts,
    }
