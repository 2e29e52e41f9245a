"""The numbers of the evaluation's tables from its per-object figures (``training.eval_objects``).

Rotation errors (plain, and symmetry-aware: ``core.symmetry``, each view's effective symmetry) are radians in,
degrees out (``starmap_ros.core.metrics.rotation_metrics``); objects without
an annotated viewpoint are left out of the rotation figures. "overall" pools the objects of a split, "mean"
averages the per-category figures (``core.metrics.category_mean``, the paper's mean column). PCK sums the
(correct, total) counts per category (``core.metrics.pck_table``). Splits whose records carry a calibrated
camera (perspective records) add the rotation metrics by off-axis angle (``OFF_AXIS_BINS_DEG``, degrees between
the optical axis and the box-centre ray).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from starmap_ros.core.metrics import category_mean, pck_table, rotation_metrics
from starmap_ros.core.viewpoint import METHODS
from training.channel_errors import channel_error_summary
from training.eval_objects import VARIANT_CHANNELS

MEAN_KEYS = ("med_err_deg", "acc_pi6", "acc_pi18", "med_err_deg_paper")
OFF_AXIS_BINS_DEG = (0.0, 10.0, 20.0, 30.0, 180.0)  # edges of the off-axis table's rows, degrees


def rotation_summary(objects: list[dict], key: str, field: str = "errors") -> dict[str, dict[str, float]]:
    """Rotation metrics of one variant/solver per category, pooled ("overall") and category-averaged ("mean").
    field: "errors" (plain geodesic error, the paper's protocol) or "sym_errors" (symmetry-aware)."""
    valid = [o for o in objects if o["viewpoint_valid"]]
    errors = np.array([np.nan if o[field][key] is None else o[field][key] for o in valid], dtype=float)
    categories = np.array([o["category"] for o in valid])
    per_category = {c: rotation_metrics(errors[categories == c]) for c in sorted(set(categories.tolist()))}
    return {**per_category, "mean": category_mean(per_category, MEAN_KEYS), "overall": rotation_metrics(errors)}


def off_axis_summary(objects: list[dict], key: str) -> dict[str, dict[str, float]]:
    """Rotation metrics of one variant/solver per off-axis bin ("0-10", ..., "30+" degrees); empty when no
    object has an off-axis angle (no calibrated camera)."""
    valid = [o for o in objects if o["viewpoint_valid"] and o.get("off_axis_deg") is not None]
    if not valid:
        return {}
    angles = np.array([o["off_axis_deg"] for o in valid], dtype=float)
    errors = np.array([np.nan if o["errors"][key] is None else o["errors"][key] for o in valid], dtype=float)
    table = {}
    edges = OFF_AXIS_BINS_DEG
    for low, high in zip(edges[:-1], edges[1:]):
        inside = (angles >= low) & (angles < high)
        if inside.any():
            name = f"{low:g}+" if high == edges[-1] else f"{low:g}-{high:g}"
            table[name] = rotation_metrics(errors[inside])
    return table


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
    """A split's figures: object count, categories, rotation tables per "variant/solver", PCK, channel errors."""
    keys = [f"{variant}/{method}" for variant in VARIANT_CHANNELS for method in METHODS]
    return {
        "n": len(objects),
        "categories": sorted({o["category"] for o in objects}),
        "rotation": {key: rotation_summary(objects, key) for key in keys},
        "rotation_sym": {key: rotation_summary(objects, key, "sym_errors") for key in keys},
        "pck": pck_summary(objects),
        "channels": channel_error_summary(objects),
        "crops": {kind: sum(1 for o in objects if o.get("crop") == kind) for kind in ("perspective", "affine")},
        "off_axis": off_axis_summary(objects, "predicted/depth"),
    }
