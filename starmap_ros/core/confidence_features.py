"""Features of one solved object for the orientation confidence (``core.confidence.ConfidenceModel`` reads them).

``confidence_features`` turns what the pipeline already has for one object (canonical points, view-frame points,
peak scores, the solver's residual and scale, the box, and the category template's nearest points when the
category has a template) into a fixed-order vector named by ``FEATURE_NAMES``. Features in ``IMPUTED_FEATURES``
may be NaN (no template for the object's category): the model then reads them as their fit mean (no evidence
either way); any other non-finite feature means no confidence.

Second-best solution. For fixed rotation R the best scale gives the weighted residual
``var_p - max(tr(R^T C), 0)^2 / var_q`` (C: weighted cross-covariance of view and canonical points), and
``tr(R^T C) = u^T N u`` for Horn's symmetric 4x4 matrix N and R's unit quaternion u. The best rotation is N's top
eigenvector; the best rotation a half turn (180 deg) away from it, whose quaternion is orthogonal, is the second
eigenvector. Its residual, and that of the front/back flip ``R @ rot_z(pi)`` about the canonical up axis, measure
how ambiguous the fit is. (Fitting the flipped canonical points ``rot_z(pi) @ q`` freely would give the same
residual as q, so the flip is evaluated at its fixed rotation.)

Template agreement. Each keypoint's nearest template point (``keypoint_ids.nearest_template_points``) is where
the category's CAD models put that keypoint; ``template_distance`` is how far the predicted canonical coordinates
are from it, and ``template_angle`` the angle between the rotation fitted to the predicted canonical points and
the one fitted to those template points: where the network's canonical coordinates do not look like its
category, the orientation built on them is less likely right.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starmap_ros.core.geometry import rot_z, rotation_error, similarity_transform
from starmap_ros.core.viewpoint import solve_pnp_points

FEATURE_NAMES = (
    "residual",                # the solver's weighted RMS alignment residual, crop-side units
    "log_residual",            # ln(residual + 1e-3)
    "residual_over_spread",    # residual / RMS spread of the view-frame points (dimensionless)
    "mean_peak_score",         # mean starmap peak value of the keypoints used
    "max_peak_score",
    "num_keypoints",
    "keypoint_spread",         # RMS distance of the keypoints from their weighted centre in the image plane, crop-side
    "scale",                   # similarity scale, crop-side units per canonical unit
    "half_turn_gap",           # residual of the best half-turn-away rotation minus the best residual, crop-side
    "half_turn_ratio",         # best residual / half-turn residual, in [0, 1]; 1 = fully ambiguous
    "up_flip_gap",             # residual at R @ rot_z(pi) (front/back flip) minus the best residual, crop-side
    "box_size_px",             # longer side of the detection box, image pixels
    "log_box_size_px",
    "depth_pnp_angle",         # radians between the depth (3D) solution and the 2D (pnp) one of the same points
    "canview_spread",          # weighted RMS spread of the predicted canonical points, canonical units
    "depth_range",             # max - min predicted depth of the keypoints, crop-side units
    "template_distance",       # weighted mean distance canview -> nearest template point, canonical units (NaN: none)
    "template_angle",          # radians between the fits of canview and of those template points (NaN: none)
)
# may be NaN (the category has no template): the model reads them as their fit mean, no evidence either way
IMPUTED_FEATURES = ("template_distance", "template_angle")


def _horn_matrix(s: np.ndarray) -> np.ndarray:
    """Horn's (4, 4) N with u^T N u = tr(R(u)^T C) for S = C^T (source x destination), u = (w, x, y, z)."""
    return np.array([
        [s[0, 0] + s[1, 1] + s[2, 2], s[1, 2] - s[2, 1], s[2, 0] - s[0, 2], s[0, 1] - s[1, 0]],
        [s[1, 2] - s[2, 1], s[0, 0] - s[1, 1] - s[2, 2], s[0, 1] + s[1, 0], s[2, 0] + s[0, 2]],
        [s[2, 0] - s[0, 2], s[0, 1] + s[1, 0], -s[0, 0] + s[1, 1] - s[2, 2], s[1, 2] + s[2, 1]],
        [s[0, 1] - s[1, 0], s[2, 0] + s[0, 2], s[1, 2] + s[2, 1], -s[0, 0] - s[1, 1] + s[2, 2]],
    ])


@dataclass(frozen=True)
class AlignmentTerms:
    """Weighted second moments of one object's alignment. var_q, var_p: weighted variances (canonical, view
    crop-side units^2); cross: (3, 3) sum_i w_i p_i q_i^T of the centred points; traces: Horn's eigenvalues
    (descending), the values of tr(R^T cross) at N's eigenvectors; quaternions: (4, 4) columns (w, x, y, z)."""

    var_q: float
    var_p: float
    cross: np.ndarray
    traces: np.ndarray
    quaternions: np.ndarray

    def residual_at_trace(self, trace: float) -> float:
        """Weighted RMS residual (crop-side units) of a rotation with tr(R^T cross) = trace, best scale >= 0."""
        return math.sqrt(max(self.var_p - max(trace, 0.0) ** 2 / max(self.var_q, 1e-300), 0.0))

    def residual_at_rotation(self, rotation: np.ndarray) -> float:
        return self.residual_at_trace(float(np.trace(np.asarray(rotation).T @ self.cross)))


def alignment_terms(canview, points_view, scores) -> AlignmentTerms:
    """Moments of the weighted alignment of canonical points (N, 3) to view-frame points (N, 3), weights (N,)."""
    q = np.asarray(canview, dtype=np.float64).reshape(-1, 3)
    p = np.asarray(points_view, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(scores, dtype=np.float64).reshape(-1)
    if not (q.shape == p.shape and w.shape == (q.shape[0],)):
        raise ValueError(f"alignment_terms: need canview (N, 3), points_view (N, 3), scores (N,); got {q.shape}, "
                         f"{p.shape}, {w.shape}")
    if q.shape[0] < 3 or not np.all(w >= 0) or w.sum() <= 0:
        raise ValueError("alignment_terms: needs >= 3 points and non-negative scores with a positive sum")
    w = w / w.sum()
    q_c, p_c = q - w @ q, p - w @ p
    cross = (p_c * w[:, None]).T @ q_c
    eigenvalues, eigenvectors = np.linalg.eigh(_horn_matrix(cross.T))
    order = np.argsort(eigenvalues)[::-1]
    return AlignmentTerms(float(w @ np.sum(q_c**2, axis=1)), float(w @ np.sum(p_c**2, axis=1)), cross,
                          eigenvalues[order], eigenvectors[:, order])


def confidence_features(canview, points_view, scores, box_xyxy, rotation, residual: float,
                        scale: float, template_points=None) -> np.ndarray:
    """The feature vector (len(FEATURE_NAMES),) of one solved object, in ``FEATURE_NAMES`` order.

    canview (N, 3) canonical units; points_view (N, 3) view frame (x right, y up, z toward the camera),
    crop-side units (``Keypoints.points`` or ``view_points_from_image``); scores (N,) peak values (the solver's
    weights); box_xyxy (4,) image px; rotation (3, 3) canonical -> view and residual, scale: the solver's
    (``ViewpointSolution`` / ``ObjectResult``); template_points (N, 3) canonical units, each keypoint's nearest
    point of its category's template (``keypoint_ids.nearest_template_points``), or None (no template: the
    ``IMPUTED_FEATURES`` are NaN). Raises ValueError for fewer than 3 points or non-finite input.
    """
    terms = alignment_terms(canview, points_view, scores)
    values = [float(residual), float(scale)] + np.asarray(box_xyxy, dtype=np.float64).reshape(4).tolist()
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(terms.cross))):
        raise ValueError("confidence_features: residual, scale, box and points must be finite")
    w = np.asarray(scores, dtype=np.float64) / float(np.sum(scores))
    points = np.asarray(points_view, dtype=np.float64)
    p = points[:, :2]
    spread = math.sqrt(float(w @ np.sum((p - w @ p) ** 2, axis=1)))
    best = terms.residual_at_trace(float(terms.traces[0]))
    half_turn = terms.residual_at_trace(float(terms.traces[1]))
    flip = terms.residual_at_rotation(np.asarray(rotation, dtype=np.float64) @ rot_z(math.pi))
    box = np.asarray(box_xyxy, dtype=np.float64).reshape(4)
    box_size = max(float(box[2] - box[0]), float(box[3] - box[1]), 1e-6)
    _, fitted, _ = similarity_transform(canview, points_view, scores)  # the 3D fit both agreement features compare
    named = {
        "residual": float(residual), "log_residual": math.log(max(float(residual), 0.0) + 1e-3),
        "residual_over_spread": float(residual) / max(math.sqrt(terms.var_p), 1e-9),
        "mean_peak_score": float(np.mean(scores)), "max_peak_score": float(np.max(scores)),
        "num_keypoints": float(len(w)), "keypoint_spread": spread, "scale": float(scale),
        "half_turn_gap": half_turn - best, "half_turn_ratio": best / half_turn if half_turn > 1e-12 else 1.0,
        "up_flip_gap": flip - best, "box_size_px": box_size, "log_box_size_px": math.log(box_size),
        "depth_pnp_angle": depth_pnp_angle(canview, points_view, scores, fitted),
        "canview_spread": math.sqrt(max(terms.var_q, 0.0)),
        "depth_range": float(np.max(points[:, 2]) - np.min(points[:, 2])),
        **template_agreement(canview, points_view, scores, template_points, fitted),
    }
    return np.array([named[name] for name in FEATURE_NAMES])


def template_agreement(canview, points_view, scores, template_points, rotation_3d) -> dict[str, float]:
    """``template_distance`` (canonical units) and ``template_angle`` (radians, pi when the template points are
    degenerate, e.g. all one point) of one object; both NaN without template points (module docstring).
    rotation_3d: the similarity fit of canview to points_view (3, 3)."""
    if template_points is None:
        return {"template_distance": math.nan, "template_angle": math.nan}
    q = np.asarray(canview, dtype=np.float64)
    t = np.asarray(template_points, dtype=np.float64).reshape(q.shape)
    w = np.asarray(scores, dtype=np.float64)
    if not np.all(np.isfinite(t)):
        raise ValueError("confidence_features: template points must be finite")
    distance = float(np.sum(w * np.linalg.norm(q - t, axis=1)) / np.sum(w))
    try:
        _, rotation_template, _ = similarity_transform(t, points_view, w)
    except ValueError:
        return {"template_distance": distance, "template_angle": math.pi}
    return {"template_distance": distance, "template_angle": float(rotation_error(rotation_3d, rotation_template))}


def depth_pnp_angle(canview, points_view, scores, rotation_3d=None) -> float:
    """Angle (radians) between the rotation fitted to the 3D view points (the depth solver's) and the one fitted
    to their image-plane part alone (the pnp solver's): where the regressed depth disagrees with what the 2D
    layout of the keypoints implies, one of them is wrong. pi when the 2D fit is degenerate. rotation_3d: that
    3D fit if the caller has it (else fitted here)."""
    q = np.asarray(canview, dtype=np.float64)
    p = np.asarray(points_view, dtype=np.float64)
    w = np.asarray(scores, dtype=np.float64)
    if rotation_3d is None:
        _, rotation_3d, _ = similarity_transform(q, p, w)
    try:
        rotation_2d = solve_pnp_points(q, p[:, :2], w).rotation
    except ValueError:
        return math.pi
    return float(rotation_error(rotation_3d, rotation_2d))


def view_points_from_image(keypoints_xy, depth, transform) -> np.ndarray:
    """View-frame points (N, 3), crop-side units, from image px keypoints (N, 2) and depth (N,) of a crop.

    ``transform``: the object's ``CropTransform`` (``image_to_crop`` and ``size``). Equal to the decoder's
    lifted points up to a constant offset (half a grid cell), which the alignment's translation absorbs.
    """
    crop = np.asarray(transform.image_to_crop(keypoints_xy), dtype=np.float64).reshape(-1, 2)
    size = float(transform.size)
    return np.column_stack([(crop[:, 0] + 0.5) / size, 1.0 - (crop[:, 1] + 0.5) / size,
                            np.asarray(depth, dtype=np.float64).reshape(-1)])


def object_fit_points(obj) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """(canview (K, 3) canonical units, view-frame points (K, 3) crop-side units, peak scores (K,), usable (N,)
    bool) of the K keypoints of a ``runtime.pipeline.ObjectResult`` (read by attribute) that have a finite,
    positive score: the points its depth solution was fitted to. None without an estimate or with fewer than 3."""
    if obj.rotation_view is None or obj.residual is None or obj.scale is None or obj.transform is None:
        return None
    scores = np.asarray(obj.keypoint_scores)
    usable = np.isfinite(scores) & (scores > 0)
    if int(usable.sum()) < 3:
        return None
    points = view_points_from_image(obj.keypoints_xy, obj.depth, obj.transform)[usable]
    return np.asarray(obj.canview)[usable], points, scores[usable], usable


def object_confidence_features(obj) -> np.ndarray | None:
    """Features of a ``runtime.pipeline.ObjectResult`` (read by attribute; its ``template_points``, if it has
    them, give the template features), or None without an estimate."""
    fit = object_fit_points(obj)
    if fit is None:
        return None
    canview, points, scores, usable = fit
    template = getattr(obj, "template_points", None)
    try:
        return confidence_features(canview, points, scores, obj.box, obj.rotation_view, obj.residual, obj.scale,
                                   None if template is None else np.asarray(template)[usable])
    except ValueError:
        return None  # degenerate or non-finite points: no confidence rather than a wrong one
