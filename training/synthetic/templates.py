"""Per-category keypoint templates: the mean canonical location of each named keypoint over many instances.

This is the paper's category template (the mean over a category's CAD models) for the procedural categories.
The result is a ``starmap_ros.core.keypoint_ids.Template`` per category, written in the JSON of
``keypoint_ids.templates_to_json`` ({"categories": {cat: {"names": [...], "points": [[x, y, z], ...]}}}),
names in the category's full fixed order. Canonical units (largest side 1).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from starmap_ros.core.keypoint_ids import Template, templates_to_json
from training.synthetic.categories import CATEGORIES, EXTRA_CATEGORIES, build_instance, get_category

DEFAULT_INSTANCES = 200


def default_template_categories() -> tuple[str, ...]:
    """The categories of every cache's templates.json: all but ``EXTRA_CATEGORIES``, sorted."""
    return tuple(sorted(c for c in CATEGORIES if c not in EXTRA_CATEGORIES))


def template_seed(seed: int, category: str, index: int) -> int:
    """The instance seed (>= 0) of the ``index``-th template instance of ``category``."""
    # The extra categories come after the sorted others, so adding them moved no existing template's seeds.
    names = list(default_template_categories()) + list(EXTRA_CATEGORIES)
    return int(np.random.SeedSequence([seed, names.index(category), index, 0x7E]).generate_state(1)[0] >> 1)


def category_template(category: str, instances: int = DEFAULT_INSTANCES, seed: int = 0) -> Template:
    """Mean canonical keypoints of ``category`` over at least ``instances`` random instances.

    Sampling goes on past ``instances`` until every name of the category has occurred (rare variants with
    few instances), so every template point is a real mean; a name never built raises ValueError.
    """
    spec = get_category(category)
    if instances < 1:
        raise ValueError(f"instances must be >= 1, got {instances}")
    sums = {name: np.zeros(3) for name in spec.keypoint_names}
    counts = dict.fromkeys(spec.keypoint_names, 0)
    limit = max(20 * instances, 2000)
    i = 0
    while i < instances or (min(counts.values()) == 0 and i < limit):
        inst = build_instance(category, template_seed(seed, category, i))
        for name, point in zip(inst.names, inst.points):
            sums[name] += point
            counts[name] += 1
        i += 1
    missing = [name for name, n in counts.items() if n == 0]
    if missing:
        raise ValueError(f"{category}: none of {i} instances has keypoints {missing}")
    points = np.array([sums[name] / counts[name] for name in spec.keypoint_names])
    return Template(category, spec.keypoint_names, points)


def compute_templates(instances: int = DEFAULT_INSTANCES, seed: int = 0,
                      categories=None) -> dict[str, Template]:
    """Templates of ``categories`` (default: ``default_template_categories()``, the seen and novel ones)."""
    names = categories or default_template_categories()
    return {name: category_template(name, instances, seed) for name in names}


def write_templates(path, templates: dict[str, Template]) -> None:
    """Write templates as JSON (the format ``starmap_ros.core.keypoint_ids.load_templates`` reads)."""
    Path(path).write_text(json.dumps(templates_to_json(templates), indent=1) + "\n", encoding="utf-8")
