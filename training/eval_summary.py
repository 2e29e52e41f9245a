"""The numbers of the evaluation's tables from its per-object figures (``training.eval_objects``).

Rotation errors are radians in, degrees out (``starmap_ros.core.metrics.rotation_metrics``); objects without
an annotated viewpoint are left out of the rotation figures. "overall" pools the objects of a split, "mean"
averages the per-category figures (``core.metrics.category_mean``, the paper's mean column). PCK sums the
(correct, total) counts per category (``core.metrics.pck_table``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from starmap_ros.core.metrics import category_mean, pck_table, rotation_metrics
from starmap_ros.core.viewpoint import METHODS
from training.channel_errors import channel_error_summary
from training.eval_objects import VARIANT_CHANNELS

MEAN_KEYS = ("med_err_deg", "acc_pi6", "acc_pi18", "med_err_deg_paper")


def rotation_summary(objects: list[dict], key: str) -> dict[str, dict[str, float]]:
    """Rotation metrics of one variant/solver per category, pooled ("overall") and category-averaged ("mean")."""
    valid = [o for o in objects if o["viewpoint_valid"]]
    errors = np.array([np.nan if o["errors"][key] is None else o["errors"][key] for o in valid], dtype=float)
    categories = np.array([o["category"] for o in valid])
    per_category = {c: rotation_metrics(errors[categories == c]) for c in sorted(set(categories.tolist()))}
    return {**per_category, "mean": category_mean(per_category, MEAN_KEYS), "overall": rotation_metrics(errors)}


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
        "pck": pck_summary(objects),
        "channels": channel_error_summary(objects),
    }
