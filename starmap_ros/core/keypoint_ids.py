"""Keypoint identity: which semantic keypoint of its category a detected keypoint is.

A category's template is the mean canonical (CanView) location of each of its named keypoints over the
category's CAD models. A detected keypoint takes the identity of the template point nearest to its predicted
canview coordinates (canonical units: the object's largest side is 1), or -1 when that point is farther than
an optional cut-off. Nothing in the network is category-specific; only this lookup uses the category.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Template:
    """A category's mean canonical keypoints: names (K,), points (K, 3) in canonical units."""

    category: str
    names: tuple[str, ...]
    points: np.ndarray

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] != len(self.names):
            raise ValueError(f"template {self.category!r}: {len(self.names)} names but points of shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"template {self.category!r}: points must be finite")
        object.__setattr__(self, "points", pts)


def assign_keypoint_ids(canview, template: Template, max_distance: float | None = None
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-template identities for (N, 3) canview points.

    Returns ids (N,) int64 (template index, -1 beyond ``max_distance`` or for non-finite points) and the
    distances (N,) to the nearest template point in canonical units (inf for non-finite points). Several
    keypoints may take the same id (no exclusivity), as in the paper.
    """
    q = np.asarray(canview, dtype=np.float64).reshape(-1, 3)
    if q.shape[0] == 0 or len(template.names) == 0:
        return np.full(q.shape[0], -1, dtype=np.int64), np.full(q.shape[0], np.inf)
    diff = q[:, None, :] - template.points[None, :, :]
    dist = np.sqrt(np.sum(diff**2, axis=2))
    ids = np.argmin(np.where(np.isnan(dist), np.inf, dist), axis=1).astype(np.int64)
    best = dist[np.arange(q.shape[0]), ids]
    finite = np.isfinite(best)
    best = np.where(finite, best, np.inf)
    reject = ~finite
    if max_distance is not None:
        reject |= best > max_distance
    ids[reject] = -1
    return ids, best


def nearest_template_points(canview, template: Template) -> np.ndarray:
    """(N, 3) canonical units: for each of the (N, 3) canview points the nearest point of ``template`` (the
    point its id names, with no distance cut-off); NaN rows for non-finite points or an empty template."""
    ids, _ = assign_keypoint_ids(canview, template)
    out = np.full((len(ids), 3), np.nan)
    out[ids >= 0] = template.points[ids[ids >= 0]]
    return out


def templates_from_json(data: dict) -> dict[str, Template]:
    """Templates from the JSON object {"categories": {name: {"names": [...], "points": [[x, y, z], ...]}}}."""
    if not isinstance(data, dict) or not isinstance(data.get("categories"), dict):
        raise ValueError('templates JSON must be an object with a "categories" object')
    templates = {}
    for category, entry in data["categories"].items():
        try:
            names = tuple(str(n) for n in entry["names"])
            points = np.asarray(entry["points"], dtype=np.float64).reshape(len(names), 3)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"templates JSON: category {category!r} is malformed ({exc})") from exc
        templates[str(category)] = Template(str(category), names, points)
    return templates


def templates_to_json(templates: dict[str, Template]) -> dict:
    """The JSON object of ``templates_from_json``."""
    return {"categories": {name: {"names": list(t.names), "points": t.points.round(6).tolist()}
                           for name, t in sorted(templates.items())}}


def load_templates(path) -> dict[str, Template]:
    """Load templates from a JSON file; a missing or malformed file raises ValueError naming it."""
    p = Path(path)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ValueError(f"templates file {p} does not exist") from exc
    except json.JSONDecodeError as exc:
        raise ValueError(f"templates file {p} is not valid JSON ({exc})") from exc
    return templates_from_json(data)
