"""Orientation confidence: the calibrated model that reads a solved object's features.

``core.confidence_features`` turns what the pipeline already has for one object into a fixed-order vector named by
``FEATURE_NAMES`` (re-exported here with ``object_confidence_features``). ``ConfidenceModel`` maps that vector to
the probability that the orientation error is below ``max_error`` (30 degrees) through standardisation, a logistic
regression (plus an optional per-category logit offset: the detector's class is a prior, some categories are
harder) and an optional isotonic table, and to a rotation covariance (3, 3) in the optical frame: the expected
outer product of the error rotation vector ``so3_log(R_true @ R_pred^T)`` (rad^2, axes of the optical frame, the
ROS pose-covariance convention), tabulated against the calibrated probability. The model is plain JSON (``to_json``
/ ``from_json``); the fit is ``python -m training.calibrate``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from starmap_ros.core.confidence_features import (
    FEATURE_NAMES,
    IMPUTED_FEATURES,
    confidence_features,
    object_confidence_features,
)

__all__ = ["DEFAULT_MAX_ERROR", "FEATURE_NAMES", "IMPUTED_FEATURES", "ConfidenceModel", "confidence_features",
           "object_confidence_features", "sigmoid"]

FORMAT = "starmap_confidence"
VERSION = 1
DEFAULT_MAX_ERROR = math.pi / 6.0
_LOGIT_EPS = 1e-6  # calibrated probabilities are clipped to [eps, 1 - eps] before an offset on their logit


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
    it on held-out categories, ``training.calibrate``; 0 = the average prior); unseen_offset_after_table: where
    that offset acts. False (files that lack the field): added to the logit before the isotonic table, like the
    seen offsets. True (what ``training.calibrate`` fits now): added to the logit of the calibrated probability,
    ``sigmoid(logit(table(sigmoid(z))) + offset)``: the table is fitted on seen categories, so a shift before it
    would move unseen objects into regions only seen objects calibrated (its flat 0 at the bottom, say); info: fit
    metrics (not used to predict)."""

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
    unseen_offset_after_table: bool = False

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
        object.__setattr__(self, "unseen_offset_after_table", bool(self.unseen_offset_after_table))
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
        return self.impute(x)

    def impute(self, features) -> np.ndarray:
        """A copy of features (F,) or (N, F) with NaN in the ``IMPUTED_FEATURES`` columns (no template for the
        category) replaced by the fit mean: standardised to 0, they move the logit neither way."""
        x = np.array(features, dtype=np.float64)
        for j, name in enumerate(self.feature_names):
            if name in IMPUTED_FEATURES:
                column = x[..., j]
                x[..., j] = np.where(np.isnan(column), self.mean[j], column)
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

    def _is_unseen(self, categories, n: int) -> np.ndarray:
        """(n,) bool: the objects whose category gets ``unseen_category_offset`` (``offsets``)."""
        if categories is None:
            return np.zeros(n, bool)
        names = [categories] if isinstance(categories, str) else list(categories)
        return np.array([self._unseen_name(c) for c in names], dtype=bool).reshape(-1)

    def _unseen_name(self, category: str | None) -> bool:
        return category is not None and str(category) != "" and str(category) not in self.category_offsets

    def category_offset(self, category: str | None) -> float:
        """The logit offset of one category name (``offsets``)."""
        if self._unseen_name(category):
            return self.unseen_category_offset
        return 0.0 if category is None else self.category_offsets.get(str(category), 0.0)

    def logistic_probability(self, features, categories=None) -> np.ndarray | float:
        """The uncalibrated logistic probability, (N,) or a float; NaN where a feature is not finite (except
        a NaN ``IMPUTED_FEATURES`` value, read as the fit mean).
        categories: None, one name (for (F,) features) or N names (``offsets``)."""
        x = self._check(features)
        z = ((x - self.mean) / self.std) @ self.weights + self.bias
        if categories is not None:
            z = z + np.reshape(self.offsets(categories, int(np.size(z))), np.shape(z))
        p = sigmoid(z)
        return float(p) if np.ndim(p) == 0 else p

    def predict(self, features, categories=None) -> np.ndarray | float:
        """Probability in [0, 1] that the rotation error is below ``max_error``: a float for (F,) features,
        (N,) for (N, F); categories as for ``logistic_probability``. NaN where a feature is not finite (except
        the ``IMPUTED_FEATURES``: ``impute``)."""
        after = self.unseen_offset_after_table and len(self.isotonic_x) and categories is not None
        if not after:
            p = np.asarray(self.logistic_probability(features, categories), dtype=np.float64)
            p = self.calibrate(p)
            return float(p) if p.ndim == 0 else p
        x = self._check(features)
        z = np.atleast_1d(((x - self.mean) / self.std) @ self.weights + self.bias)
        unseen = self._is_unseen(categories, len(z))
        seen_offsets = np.where(unseen, 0.0, np.reshape(self.offsets(categories, len(z)), len(z)))
        p = self.calibrate(sigmoid(z + seen_offsets))
        p[unseen] = self.shift_calibrated(p[unseen], self.unseen_category_offset)
        return float(p[0]) if np.ndim(x) == 1 else p

    def calibrate(self, probabilities) -> np.ndarray:
        """The isotonic table (if any) applied to logistic probabilities, any shape; NaN stays NaN."""
        p = np.asarray(probabilities, dtype=np.float64)
        if not len(self.isotonic_x):
            return p
        return np.where(np.isfinite(p), np.interp(p, self.isotonic_x, self.isotonic_y), np.nan)

    @staticmethod
    def shift_calibrated(probabilities, offset) -> np.ndarray:
        """sigmoid(logit(p) + offset) of calibrated probabilities p, any shape (p clipped to [1e-6, 1 - 1e-6]
        first: the table's 0 and 1 stay near them)."""
        p = np.clip(np.asarray(probabilities, dtype=np.float64), _LOGIT_EPS, 1.0 - _LOGIT_EPS)
        return sigmoid(np.log(p) - np.log1p(-p) + offset)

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
                             "unseen_category_offset": self.unseen_category_offset,
                             "unseen_offset_after_table": self.unseen_offset_after_table},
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
                       float(obj["logistic"].get("unseen_category_offset", 0.0)),
                       bool(obj["logistic"].get("unseen_offset_after_table", False)))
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
