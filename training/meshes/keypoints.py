"""Named keypoints on a real mesh: per-category anchors in the canonical box, snapped to the nearest surface point.

An anchor is given as fractions (fx, fy, fz) in [-1, 1] of the half sides of the mesh's canonical bounding box
(canonical frame: +x the object's own left, -y its front, +z up), so the corner (1, -1, 1) is the top front
left corner and (0, -1, 0) the middle of the front face. Each anchor is moved to the closest point of the mesh
surface, so every instance of a category gets the same named keypoints, in the order of the category's list in
``training.synthetic.categories`` (templates and keypoint ids work as for procedural meshes). Names not listed
here for a category (mirrors, spokes, shelves, ...) are simply absent, as variants are on procedural instances.
"""

from __future__ import annotations

import numpy as np

from training.synthetic.categories import get_category

_SEAT_Z = -0.1  # seat height as a box fraction: seats sit a little below half the height of chairs and sofas


def _corners(prefix: str, z: float, y_front: float = -1.0, y_back: float = 1.0, x: float = 1.0) -> dict:
    return {f"{prefix}front_left": (x, y_front, z), f"{prefix}front_right": (-x, y_front, z),
            f"{prefix}back_left": (x, y_back, z), f"{prefix}back_right": (-x, y_back, z)}


def _legs() -> dict:
    return {f"leg_{k}_bottom": v for k, v in _corners("", -1.0).items()}


ANCHORS: dict[str, dict[str, tuple[float, float, float]]] = {
    "car": {"wheel_front_left": (1.0, -0.62, -0.7), "wheel_front_right": (-1.0, -0.62, -0.7),
            "wheel_back_left": (1.0, 0.62, -0.7), "wheel_back_right": (-1.0, 0.62, -0.7),
            "front_light_left": (0.7, -1.0, -0.2), "front_light_right": (-0.7, -1.0, -0.2),
            "rear_light_left": (0.7, 1.0, 0.0), "rear_light_right": (-0.7, 1.0, 0.0),
            "roof_front_left": (0.55, -0.15, 1.0), "roof_front_right": (-0.55, -0.15, 1.0),
            "roof_back_left": (0.55, 0.4, 1.0), "roof_back_right": (-0.55, 0.4, 1.0)},
    "chair": {**_corners("seat_", _SEAT_Z, -0.9, 0.6, 0.85),
              "back_top_left": (0.75, 1.0, 1.0), "back_top_right": (-0.75, 1.0, 1.0), **_legs()},
    "bench": {**_corners("seat_", _SEAT_Z, -1.0, 0.6), "back_top_left": (1.0, 1.0, 1.0),
              "back_top_right": (-1.0, 1.0, 1.0), **_legs()},
    "sofa": {"seat_front_left": (0.75, -1.0, _SEAT_Z), "seat_front_right": (-0.75, -1.0, _SEAT_Z),
             "back_top_left": (0.8, 1.0, 1.0), "back_top_right": (-0.8, 1.0, 1.0),
             "arm_front_top_left": (1.0, -1.0, 0.4), "arm_front_top_right": (-1.0, -1.0, 0.4),
             "arm_back_top_left": (1.0, 0.6, 0.4), "arm_back_top_right": (-1.0, 0.6, 0.4),
             "base_front_left": (1.0, -1.0, -1.0), "base_front_right": (-1.0, -1.0, -1.0),
             "base_back_left": (1.0, 1.0, -1.0), "base_back_right": (-1.0, 1.0, -1.0)},
    "diningtable": {**_corners("top_", 1.0), "top_front": (0.0, -1.0, 1.0), "top_back": (0.0, 1.0, 1.0),
                    "top_left": (1.0, 0.0, 1.0), "top_right": (-1.0, 0.0, 1.0), **_legs()},
    "cabinet": {**{f"top_{k}": v for k, v in _corners("", 1.0).items()},
                **{f"bottom_{k}": v for k, v in _corners("", -1.0).items()}},
    "bookshelf": {**{f"top_{k}": v for k, v in _corners("", 1.0).items()},
                  "bottom_front_left": (1.0, -1.0, -1.0), "bottom_front_right": (-1.0, -1.0, -1.0)},
    "bed": {"headboard_top_left": (1.0, 1.0, 1.0), "headboard_top_right": (-1.0, 1.0, 1.0),
            "mattress_front_left": (1.0, -1.0, -0.2), "mattress_front_right": (-1.0, -1.0, -0.2),
            "bottom_front_left": (1.0, -1.0, -1.0), "bottom_front_right": (-1.0, -1.0, -1.0),
            "bottom_back_left": (1.0, 1.0, -1.0), "bottom_back_right": (-1.0, 1.0, -1.0)},
    "tvmonitor": {"screen_top_left": (1.0, -1.0, 1.0), "screen_top_right": (-1.0, -1.0, 1.0),
                  "screen_bottom_left": (1.0, -1.0, -0.3), "screen_bottom_right": (-1.0, -1.0, -0.3),
                  "back_top_left": (1.0, 0.3, 1.0), "back_top_right": (-1.0, 0.3, 1.0),
                  "base_front_left": (0.4, -1.0, -1.0), "base_front_right": (-0.4, -1.0, -1.0),
                  "base_back_left": (0.4, 1.0, -1.0), "base_back_right": (-0.4, 1.0, -1.0)},
    "bottle": {"top_center": (0.0, 0.0, 1.0), "shoulder_front": (0.0, -1.0, 0.4), "shoulder_back": (0.0, 1.0, 0.4),
               "shoulder_left": (1.0, 0.0, 0.4), "shoulder_right": (-1.0, 0.0, 0.4),
               "bottom_front": (0.0, -1.0, -1.0), "bottom_back": (0.0, 1.0, -1.0),
               "bottom_left": (1.0, 0.0, -1.0), "bottom_right": (-1.0, 0.0, -1.0)},
    # Bus: body corners (bottom at the sill, above the wheels) and the outer hubs of the front and back axles,
    # at the procedural builder's proportions (axles 15-25 % of the length in from each end).
    "bus": {**{f"{fb}_top_{side}": (sx, sy, 1.0) for fb, sy in (("front", -1.0), ("back", 1.0))
               for side, sx in (("left", 1.0), ("right", -1.0))},
            **{f"{fb}_bottom_{side}": (sx, sy, -0.8) for fb, sy in (("front", -1.0), ("back", 1.0))
               for side, sx in (("left", 1.0), ("right", -1.0))},
            "wheel_front_left": (1.0, -0.63, -0.72), "wheel_front_right": (-1.0, -0.63, -0.72),
            "wheel_back_left": (1.0, 0.6, -0.72), "wheel_back_right": (-1.0, 0.6, -0.72)},
    # Boat: hull points only (cabins and masts differ too much between real boats to anchor in a box); the deck
    # lies low in a box that holds the superstructure, so deck anchors sit below mid-height and snap onto it.
    "boat": {"bow": (0.0, -1.0, -0.3), "stern_left": (0.8, 1.0, -0.4), "stern_right": (-0.8, 1.0, -0.4),
             "stern_bottom": (0.0, 1.0, -1.0), "deck_mid_left": (1.0, 0.0, -0.5), "deck_mid_right": (-1.0, 0.0, -0.5)},
    "aeroplane": {"nose_tip": (0.0, -1.0, 0.0), "tail_end": (0.0, 1.0, 0.3), "wing_left_tip": (1.0, 0.0, 0.0),
                  "wing_right_tip": (-1.0, 0.0, 0.0), "stab_left_tip": (0.35, 0.9, 0.3),
                  "stab_right_tip": (-0.35, 0.9, 0.3), "fin_top": (0.0, 0.85, 1.0)},
}


def category_anchors(category: str) -> tuple[tuple[str, ...], np.ndarray]:
    """The category's anchored keypoint names, in its template order, and their box fractions (K, 3)."""
    if category not in ANCHORS:
        raise ValueError(f"no real-mesh keypoint anchors for category {category!r}; known: {sorted(ANCHORS)}")
    table = ANCHORS[category]
    full = get_category(category).keypoint_names
    unknown = sorted(set(table) - set(full))
    if unknown:
        raise ValueError(f"anchors {unknown} of {category} are not in the category's keypoint list")
    names = tuple(n for n in full if n in table)
    return names, np.array([table[n] for n in names], dtype=np.float64)


def closest_points_on_triangles(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point (N, 3) the closest point (N, 3) on the triangles (F, 3, 3) and that triangle's index (N,).

    Ericson's region test (Real-Time Collision Detection, 5.1.5), vectorised over the triangles per point; the
    regions are applied in reverse of his early-return order so that the first matching region wins.
    """
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    ab, ac = b - a, c - a
    best, index = np.zeros_like(points), np.zeros(len(points), dtype=np.int64)
    for i, p in enumerate(points):
        q = _closest_to_point(p, a, b, c, ab, ac)
        j = int(np.argmin(np.einsum("fi,fi->f", q - p, q - p)))
        best[i], index[i] = q[j], j
    return best, index


def _closest_to_point(p, a, b, c, ab, ac) -> np.ndarray:
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = np.einsum("fi,fi->f", ab, ap), np.einsum("fi,fi->f", ac, ap)
    d3, d4 = np.einsum("fi,fi->f", ab, bp), np.einsum("fi,fi->f", ac, bp)
    d5, d6 = np.einsum("fi,fi->f", ab, cp), np.einsum("fi,fi->f", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = 1.0 / (va + vb + vc)
        v, w = vb * denom, vc * denom
        face = a + ab * v[:, None] + ac * w[:, None]
        t_ab = np.clip(d1 / (d1 - d3), 0, 1)
        t_ac = np.clip(d2 / (d2 - d6), 0, 1)
        t_bc = np.clip((d4 - d3) / ((d4 - d3) + (d5 - d6)), 0, 1)
    out = np.where(np.isfinite(face).all(axis=1, keepdims=True), face, a)
    edge_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    out = np.where(edge_bc[:, None], b + (c - b) * np.nan_to_num(t_bc)[:, None], out)
    edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    out = np.where(edge_ac[:, None], a + ac * np.nan_to_num(t_ac)[:, None], out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, out)
    edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    out = np.where(edge_ab[:, None], a + ab * np.nan_to_num(t_ab)[:, None], out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, out)
    out = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, out)
    return out


def snap_keypoints(category: str, vertices: np.ndarray, faces: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """The category's keypoint names and their points (K, 3) on the surface of a canonical mesh
    (vertices (V, 3), faces (F, 3)): each anchor of its bounding box snapped to the nearest surface point."""
    names, fractions = category_anchors(category)
    used = vertices[np.unique(faces)]
    lo, hi = used.min(axis=0), used.max(axis=0)
    anchors = (lo + hi) / 2.0 + fractions * (hi - lo) / 2.0
    points, _ = closest_points_on_triangles(anchors, vertices[faces])
    return names, points
