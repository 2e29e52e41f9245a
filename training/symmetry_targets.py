"""Symmetry-folded labels: what a symmetric object's CanView targets and rotation label become (issue 13).

A view's symmetry comes from its record (``extra["view_symmetry"]``, the generator's per-view effective
symmetry in ``starmap_ros.core.symmetry`` text form; records without it, e.g. Pascal3D+ or older caches, have
none). Folding, for labels in the crop camera (rotation R canonical -> view frame, canonical points (K, 3)):

- continuous: the canonical frame is turned about its up axis z by phi so the object's front faces the camera,
  R' = R rot_z(phi) = ``canonical_representative(R)``, and every canonical point p becomes rot_z(-phi) p (the
  same physical point in the turned frame; view-frame depths do not change). Views that differ only by a turn
  about z then have identical targets;
- discrete k-fold: labels unchanged, ``fold_order`` k so the loss takes the per-object minimum over the k
  equivalents (``training.losses``);
- none: unchanged, ``fold_order`` 1.
"""

from __future__ import annotations

import numpy as np

from starmap_ros.core.geometry import rot_z
from starmap_ros.core.symmetry import NO_SYMMETRY, Symmetry, canonical_representative
from training.records import SampleRecord


def record_view_symmetry(record: SampleRecord) -> Symmetry:
    """The view's effective symmetry: ``extra["view_symmetry"]``; else ``extra["symmetry"]`` when nothing can
    break it (a broken_by feature of unknown visibility counts as seen: no symmetry); else none."""
    text = record.extra.get("view_symmetry")
    if text is not None:
        return Symmetry.from_text(text)
    declared = record.extra.get("symmetry")
    if declared is None:
        return NO_SYMMETRY
    return Symmetry.from_text(declared).effective(breaking_feature_visible=True)


def fold_labels(rotation: np.ndarray, points: np.ndarray, symmetry: Symmetry
                ) -> tuple[np.ndarray, np.ndarray, int]:
    """(rotation (3, 3), canonical points (M, 3), fold_order) folded by ``symmetry`` (module docstring)."""
    r = np.asarray(rotation, dtype=np.float64)
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if symmetry.kind == "continuous":
        folded = canonical_representative(r, symmetry)
        turn = r.T @ folded  # rot_z(phi)
        # p' = rot_z(-phi) p for row vectors: p' = p @ rot_z(phi)
        return folded, p @ turn, 1
    if symmetry.kind == "discrete":
        return r.copy(), p.copy(), int(symmetry.order)
    return r.copy(), p.copy(), 1


def turn_about_up(points: np.ndarray, angle: float) -> np.ndarray:
    """Canonical points (M, 3) turned by ``angle`` radians about z (rot_z(angle) p)."""
    return np.asarray(points, dtype=np.float64).reshape(-1, 3) @ rot_z(angle).T
