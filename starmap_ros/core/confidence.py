"""Orientation confidence: features of a solved object and the calibrated model that reads them.

``confidence_features`` turns what the pipeline already has for one object (canonical points, view-frame points,
peak scores, the solver's residual and scale, the box) into a fixed-order vector named by ``FEATURE_NAMES``.
``ConfidenceModel`` maps that vector to the probability that the orientation error is below ``max_error``
(30 degrees) through standardisation, a logistic regression (plus an optional per-category logit offset: the
detector's class is a prior, some categories are harder) and an optional isotonic table, and to a rotation
covariance (3, 3) in the optical frame: the expected outer product of the error rotation vector
``so3_log(R_true @ R_pred^T)`` (rad^2, axes of the optical frame, the ROS pose-covariance convention),
tabulated against the calibrated probability. The model is plain JSON (``to_json`` / ``from_json``); the fit
is ``python -m training.calibrate``.

Second-best solution. For fixed rotation R the best scale gives the weighted residual
``var_p - max(tr(R^T C), 0)^2 / var_q`` (C: weighted cross-covariance of view and canonical points), and
``tr(R^T C) = u^T N u`` for Horn's symmetric 4x4 matrix N and R's unit quaternion u. The best rotation is N's top
eigenvector; the best rotation a half turn (180 deg) away from it, whose quaternion is orthogonal, is the second
eigenvector. Its residual, and that of the front/back flip ``R @ rot_z(pi)`` about the canonical up axis, measure
how ambiguous the fit is. (Fitting the flipped canonical points ``rot_z(pi) @ q`` freely would give the same
residual as q, so the flip is evaluated at its fixed rotation.)
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from starmap_ros.core.geometry import rot_z, rotation_error, similarity_transform
from starmap_ros.core.viewpoint import solve_pnp_points

FORMAT = "starmap_confidence"
VERSION = 1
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
)
DEFAULT_MAX_ERROR = math.pi / 6.0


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
                        scale: float) -> np.ndarray:
    """The feature vector (len(FEATURE_NAMES),) of one solved object, in ``FEATURE_NAMES`` order.

    canview (N, 3) canonical units; points_view (N, 3) view frame (x right, y up, z toward the camera),
    crop-side units (``Keypoints.points`` or ``view_points_from_image``); scores (N,) peak values (the solver's
    weights); box_xyxy (4,) image px; rotation (3, 3) canonical -> view and residual, scale: the solver's
    (``ViewpointSolution`` / ``ObjectResult``). Raises ValueError for fewer than 3 points or non-finite input.
    """
    terms = alignment_terms(canview, points_view, scores)
    values = [float(residual), float(scale)] + np.asarray(box_xyxy, dtype=np.float64).reshape(4).tolist()
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(terms.cross))):
        raise ValueError("confidence_features: residual, scale, box and points must be finite")
    w = np.asarray(scores, dtype=np.float64) / float(np.sum(scores))
    p = np.asarray(points_view, dtype=np.float64)[:, :2]
    spread = math.sqrt(float(w @ np.sum((p - w @ p) ** 2, axis=1)))
    best = terms.residual_at_trace(float(terms.traces[0]))
    half_turn = terms.residual_at_trace(float(terms.traces[1]))
    flip = terms.residual_at_rotation(np.asarray(rotation, dtype=np.float64) @ rot_z(math.pi))
    box = np.asarray(box_xyxy, dtype=np.float64).reshape(4)
    box_size = max(float(box[2] - box[0]), float(box[3] - box[1]), 1e-6)
    named = {
        "residual": float(residual), "log_residual": math.log(max(float(residual), 0.0) + 1e-3),
        "residual_over_spread": float(residual) / max(math.sqrt(terms.var_p), 1e-9),
        "mean_peak_score": float(np.mean(scores)), "max_peak_score": float(np.max(scores)),
        "num_keypoints": float(len(w)), "keypoint_spread": spread, "scale": float(scale),
        "half_turn_gap": half_turn - best, "half_turn_ratio": best / half_turn if half_turn > 1e-12 else 1.0,
        "up_flip_gap": flip - best, "box_size_px": box_size, "log_box_size_px": math.log(box_size),
        "depth_pnp_angle": depth_pnp_angle(canview, points_view, scores),
    }
    return np.array([named[name] for name in FEATURE_NAMES])


def depth_pnp_angle(canview, points_view, scores) -> float:
    """Angle (radians) between the rotation fitted to the 3D view points (the depth solver's) and the one fitted
    to their image-plane part alone (the pnp solver's): where the regressed depth disagrees with what the 2D
    layout of the keypoints implies, one of them is wrong. pi when the 2D fit is degenerate."""
    q = np.asarray(canview, dtype=np.float64)
    p = np.asarray(points_view, dtype=np.float64)
    w = np.asarray(scores, dtype=np.float64)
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


def object_confidence_features(obj) -> np.ndarray | None:
    """Features of a ``runtime.pipeline.ObjectResult`` (read by attribute), or None without an estimate."""
    if obj.rotation_view is None or obj.residual is None or obj.scale is None or obj.transform is None:
        return None
    usable = np.isfinite(obj.keypoint_scores) & (np.asarray(obj.keypoint_scores) > 0)
    if int(usable.sum()) < 3:
        return None
    points = view_points_from_image(obj.keypoints_xy, obj.depth, obj.transform)[usable]
    try:
        return confidence_features(np.asarray(obj.canview)[usable], points, np.asarray(obj.keypoint_scores)[usable],
                                   obj.box, obj.rotation_view, obj.residual, obj.scale)
    except ValueError:
        return None  # degenerate or non-finite points: no confidence rather than a wrong one


def sigmoid(z) -> np.ndarray:
    """Numerically stable logistic function."""
    z = np.asarray(z, dtype=np.float64)
    with np.errstate(invalid="ignore"):  # NaN in, NaN out
        return np.exp(-np.logaddexp(0.0, -z))


def _psd_project(matrix: np.ndarray) -> np.ndarray:
    """Nearest symmetric positive semi-definite matrix (eigenvalues clipped at 0)."""
    sym = 0.5 * (matrix + matrix.T)
    values, vectors = np.linalg.eigh(sym)
    out = (vectors * np.clip(values, 0.0, None)) @ vectors.T
    return 0.5 * (out + out.T)  # exactly symmetric after rounding


@dataclass(frozen=True, eq=False)
class ConfidenceModel:
    """Calibrated orientation confidence. mean, std (F,): standardisation; weights (F,), bias: logistic
    regression on the standardised features; isotonic_x, isotonic_y (K,): optional calibration of the logistic
    probability (piecewise linear, non-decreasing; empty = none); covariance_confidence (B,) increasing
    calibrated probabilities with covariance_matrices (B, 3, 3) rad^2 (optical frame) interpolated between them;
    max_error: radians, the error bound the probability refers to; category_offsets: category name -> logit
    offset (a per-category prior, centred: their count-weighted mean is 0); unseen_category_offset: the logit
    offset of a named category that ``category_offsets`` lacks (one the model never trained on: the fit measures
    it on held-out categories, ``training.calibrate``; 0 = the average prior); info: fit metrics (not used to
    predict)."""

    feature_names: tuple[str, ...]
    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray
    bias: float
    covariance_confidence: np.ndarray
    covariance_matrices: np.ndarray
    isotonic_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    isotonic_y: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_error: float = DEFAULT_MAX_ERROR
    info: dict = field(default_factory=dict, compare=False)
    category_offsets: dict = field(default_factory=dict)
    unseen_category_offset: float = 0.0

    def __post_init__(self) -> None:
        f = len(self.feature_names)
        arrays = {name: np.array(getattr(self, name), dtype=np.float64) for name in
                  ("mean", "std", "weights", "isotonic_x", "isotonic_y", "covariance_confidence",
                   "covariance_matrices")}
        for name, arr in arrays.items():
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "feature_names", tuple(str(n) for n in self.feature_names))
        object.__setattr__(self, "category_offsets", {str(k): float(v) for k, v in self.category_offsets.items()})
        object.__setattr__(self, "unseen_category_offset", float(self.unseen_category_offset))
        problems = [
            (all(arrays[k].shape == (f,) for k in ("mean", "std", "weights")),
             f"mean, std and weights must each have {f} values (one per feature)"),
            (np.all(arrays["std"] > 0), "std must be > 0 for every feature"),
            (arrays["isotonic_x"].shape == arrays["isotonic_y"].shape and arrays["isotonic_x"].ndim == 1,
             "isotonic_x and isotonic_y must be 1-D of equal length"),
            (np.all(np.diff(arrays["isotonic_x"]) >= 0) and np.all(np.diff(arrays["isotonic_y"]) >= 0)
             and np.all((arrays["isotonic_y"] >= 0) & (arrays["isotonic_y"] <= 1)),
             "the isotonic table must be non-decreasing in x and y, with y in [0, 1]"),
            (arrays["covariance_confidence"].ndim == 1 and len(arrays["covariance_confidence"]) >= 1
             and arrays["covariance_matrices"].shape == (len(arrays["covariance_confidence"]), 3, 3),
             "covariance_confidence (B,) and covariance_matrices (B, 3, 3) need B >= 1 entries"),
            (np.all(np.diff(arrays["covariance_confidence"]) > 0), "covariance_confidence must be increasing"),
            (math.isfinite(self.bias) and 0 < self.max_error <= math.pi, "bias finite, 0 < max_error <= pi"),
        ]
        for ok, message in problems:
            if not ok:
                raise ValueError(f"ConfidenceModel: {message}")
        if not all(np.all(np.isfinite(a)) for a in arrays.values()) or not all(
                math.isfinite(v) for v in [*self.category_offsets.values(), self.unseen_category_offset]):
            raise ValueError("ConfidenceModel: every number must be finite")
        for m in arrays["covariance_matrices"]:
            if not np.allclose(m, m.T, atol=1e-12) or np.linalg.eigvalsh(m)[0] < -1e-12:
                raise ValueError("ConfidenceModel: every covariance matrix must be symmetric positive semi-definite")

    def __eq__(self, other) -> bool:
        """Same feature names and numbers (``info`` is not compared)."""
        if not isinstance(other, ConfidenceModel):
            return NotImplemented
        mine, theirs = self.to_json(), other.to_json()
        mine.pop("info")
        theirs.pop("info")
        return mine == theirs

    __hash__ = None

    def _check(self, features) -> np.ndarray:
        x = np.asarray(features, dtype=np.float64)
        if x.shape[-1:] != (len(self.feature_names),) or x.ndim > 2:
            raise ValueError(f"ConfidenceModel: need features (F,) or (N, F) with F = {len(self.feature_names)} "
                             f"({', '.join(self.feature_names)}); got shape {x.shape}")
        return x

    def offsets(self, categories, n: int) -> np.ndarray | float:
        """Logit offsets (n,) of the objects' categories (None, or a name / a sequence of n names):
        ``category_offsets`` for a name it has, ``unseen_category_offset`` for another name (a category the model
        never trained on, or a detector class id that ``class_names`` does not map), 0 (the average prior) for
        None or an empty name (no category known)."""
        if categories is None:
            return 0.0
        names = [categories] if isinstance(categories, str) else list(categories)
        if len(names) != n:
            raise ValueError(f"ConfidenceModel: {len(names)} categories for {n} objects")
        return np.array([self.category_offset(c) for c in names])

    def category_offset(self, category: str | None) -> float:
        """The logit offset of one category name (``offsets``)."""
        if category is None or str(category) == "":
            return 0.0
        return self.category_offsets.get(str(category), self.unseen_category_offset)

    def logistic_probability(self, features, categories=None) -> np.ndarray | float:
        """The uncalibrated logistic probability, (N,) or a float; NaN where a feature is not finite.
        categories: None, one name (for (F,) features) or N names (``offsets``)."""
        x = self._check(features)
        z = ((x - self.mean) / self.std) @ self.weights + self.bias
        if categories is not None:
            z = z + np.reshape(self.offsets(categories, int(np.size(z))), np.shape(z))
        p = sigmoid(z)
        return float(p) if np.ndim(p) == 0 else p

    def predict(self, features, categories=None) -> np.ndarray | float:
        """Probability in [0, 1] that the rotation error is below ``max_error``: a float for (F,) features,
        (N,) for (N, F); categories as for ``logistic_probability``. NaN where a feature is not finite."""
        p = np.asarray(self.logistic_probability(features, categories), dtype=np.float64)
        if len(self.isotonic_x):
            p = np.where(np.isfinite(p), np.interp(p, self.isotonic_x, self.isotonic_y), np.nan)
        return float(p) if p.ndim == 0 else p

    def rotation_covariance(self, probability: float) -> np.ndarray:
        """Rotation covariance (3, 3), rad^2, optical-frame axes, at a calibrated probability (clamped to the
        table's ends; convex interpolation keeps it symmetric positive semi-definite). NaN -> the first entry."""
        c = self.covariance_confidence
        p = float(probability) if math.isfinite(float(probability)) else float(c[0])
        if len(c) == 1 or p <= c[0]:
            return _psd_project(self.covariance_matrices[0].copy())
        k = int(np.clip(np.searchsorted(c, p) - 1, 0, len(c) - 2))
        t = float(np.clip((p - c[k]) / (c[k + 1] - c[k]), 0.0, 1.0))
        return _psd_project((1 - t) * self.covariance_matrices[k] + t * self.covariance_matrices[k + 1])

    def assess(self, features, category: str | None = None) -> tuple[float, np.ndarray]:
        """(probability, covariance (3, 3)) of one object's features (F,) and category name (None: the average
        prior; ``offsets``)."""
        p = float(self.predict(np.asarray(features).reshape(-1), category))
        return p, self.rotation_covariance(p)

    def to_json(self) -> dict:
        """Plain-JSON form (numbers and lists only)."""
        return {"format": FORMAT, "version": VERSION, "feature_names": list(self.feature_names),
                "max_error_rad": self.max_error,
                "standardize": {"mean": self.mean.tolist(), "std": self.std.tolist()},
                "logistic": {"weights": self.weights.tolist(), "bias": self.bias,
                             "category_offsets": dict(sorted(self.category_offsets.items())),
                             "unseen_category_offset": self.unseen_category_offset},
                "isotonic": {"x": self.isotonic_x.tolist(), "y": self.isotonic_y.tolist()},
                "covariance": {"confidence": self.covariance_confidence.tolist(),
                               "matrices": self.covariance_matrices.tolist()},
                "info": self.info}

    @classmethod
    def from_json(cls, obj: dict, expected_features=FEATURE_NAMES) -> ConfidenceModel:
        """Model from ``to_json``'s form; raises ValueError for another format, version or feature list."""
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            raise ValueError(f"not a confidence model: expected format {FORMAT!r}")
        if obj.get("version") != VERSION:
            raise ValueError(f"confidence model version {obj.get('version')!r} is not supported (this code reads "
                             f"version {VERSION}); refit with python -m training.calibrate")
        names = tuple(obj.get("feature_names", ()))
        if expected_features is not None and names != tuple(expected_features):
            raise ValueError(f"confidence model features {list(names)} do not match this code's features "
                             f"{list(expected_features)}; refit with python -m training.calibrate")
        try:
            return cls(names, obj["standardize"]["mean"], obj["standardize"]["std"], obj["logistic"]["weights"],
                       float(obj["logistic"]["bias"]), obj["covariance"]["confidence"],
                       obj["covariance"]["matrices"], obj.get("isotonic", {}).get("x", []),
                       obj.get("isotonic", {}).get("y", []), float(obj.get("max_error_rad", DEFAULT_MAX_ERROR)),
                       dict(obj.get("info", {})), dict(obj["logistic"].get("category_offsets", {})),
                       float(obj["logistic"].get("unseen_category_offset", 0.0)))
        except (KeyError, TypeError) as error:
            raise ValueError(f"confidence model JSON is missing or mistypes a field: {error}") from error

    def save(self, path) -> None:
        Path(path).write_text(json.dumps(self.to_json(), indent=1) + "\n")

    @classmethod
    def load(cls, path, expected_features=FEATURE_NAMES) -> ConfidenceModel:
        """Read a model JSON file (see ``from_json``); the error names the file."""
        try:
            return cls.from_json(json.loads(Path(path).read_text()), expected_features)
        except (OSError, ValueError) as error:
            raise ValueError(f"cannot load the confidence model {path}: {error}") from error
