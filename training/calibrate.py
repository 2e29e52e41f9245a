"""Fit the orientation-confidence model (``starmap_ros.core.confidence.ConfidenceModel``) and measure it.

Input: an .npz of held-out objects with ``features`` (N, F) in the order of ``feature_names`` (F,),
``errors`` (N,) rotation errors in radians (NaN = no estimate; such rows are left out: an object without an
estimate gets no confidence), ``split`` (N,) strings ``train`` / ``calib`` / ``test`` and optionally
``error_vectors`` (N, 3) ``so3_log(R_true @ R_pred^T)`` in the optical frame (rad) and ``group`` (N,) strings
(e.g. procedural / real_mesh / novel) for per-group figures; ``error_kind`` ("symmetry" or "plain") names the
error in ``errors`` (``training.confidence_data``), and with "symmetry" the optional ``plain_errors`` (N,) let
the report also score the confidence against the plain error (``plain_label``).

Fit: standardisation and an L2 logistic regression (Newton / IRLS) on ``train`` for the label
"error < max_error" (30 deg), with one indicator per ``category`` (N,) when the file has it (the category's logit
offset, centred: their mean is 0); then, on ``calib`` (``train`` when there is none), an isotonic calibration of
the logistic probability (pool adjacent violators) and the covariance table (equal-count bins of the calibrated
probability, mean outer product of the error vectors per bin; without error vectors mean(angle^2) / 3 per
axis). Without a ``calib`` split both are cross-fitted (``--cross-fit K``, default 5): they are fitted on
``train``'s out-of-fold logistic probabilities (each fold's from a fit on the other folds), not on the
in-sample ones, which are more extreme than any new object's and would make the calibration over-confident.
``train`` / ``calib`` objects of a ``group`` in ``UNSEEN_GROUPS`` (novel: categories the network never
trained on) stay out of those fits: with the category prior they set the model's ``unseen_category_offset``,
the logit offset that calibrates a category the fit never saw (a 1-D fit after the rest, on the logit of the
isotonic table's output: ``unseen_offset_after_table``, since the table saw seen categories only; without such
objects it is 0, the average prior), and the test report scores such groups also with offsets fitted leaving the
scored category out (``leave_one_category_out``), since the shipped offset saw the held-out objects' categories.
Metrics on ``test`` (else ``calib``, else ``train``; the report says which): expected calibration error over
equal-count bins, AUROC (rank-based, ties at mid-rank), Acc@pi/6 of the most confident fraction of objects.

    python -m training.calibrate --features F.npz --out model_confidence.json --plot reliability.png
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from starmap_ros.core.confidence import DEFAULT_MAX_ERROR, FEATURE_NAMES, IMPUTED_FEATURES, ConfidenceModel, sigmoid
from training.confidence_metrics import auroc, category_calibration, confidence_metrics

# groups (data splits) whose categories the network never trained on: they fit unseen_category_offset
UNSEEN_GROUPS = ("novel", "realmesh_novel")


def fit_logistic(x, y, l2: float = 1e-3, max_iter: int = 100, tol: float = 1e-10) -> tuple[np.ndarray, float]:
    """Weights (F,) and bias of min mean log-loss + l2/2 |w|^2 (bias not penalised), by Newton steps (IRLS)
    with step halving. x (N, F) (standardised), y (N,) in {0, 1}."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if x.ndim != 2 or x.shape[0] != y.shape[0] or x.shape[0] == 0:
        raise ValueError(f"fit_logistic: need x (N, F) and y (N,) with N > 0; got {x.shape} and {y.shape}")
    design = np.column_stack([x, np.ones(len(y))])
    penalty = np.full(design.shape[1], float(l2))
    penalty[-1] = 0.0
    theta = np.zeros(design.shape[1])

    def loss(t):
        z = design @ t
        return float(np.mean(np.logaddexp(0.0, z) - y * z) + 0.5 * np.sum(penalty * t * t))

    current = loss(theta)
    for _ in range(max_iter):
        p = sigmoid(design @ theta)
        grad = design.T @ (p - y) / len(y) + penalty * theta
        hess = (design * (p * (1 - p))[:, None]).T @ design / len(y) + np.diag(penalty + 1e-12)
        step = np.linalg.solve(hess, grad)
        size = 1.0
        while size > 1e-8 and loss(theta - size * step) > current:
            size /= 2.0
        theta = theta - size * step
        new = loss(theta)
        if abs(current - new) < tol:
            break
        current = new
    return theta[:-1], float(theta[-1])


def fit_isotonic(scores, labels) -> tuple[np.ndarray, np.ndarray]:
    """Non-decreasing least-squares fit of labels on scores (pool adjacent violators).

    Returns knots (x (K,) strictly increasing, y (K,) non-decreasing) for ``np.interp``: each pooled block
    contributes its lowest and highest score at the block's mean label, so the fit is flat within a block and
    linear between blocks; equal scores are pooled first.
    """
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels, dtype=np.float64).reshape(-1)
    if s.shape != y.shape or s.size == 0 or not np.all(np.isfinite(s)):
        raise ValueError("fit_isotonic: need finite scores and labels of the same length (N > 0)")
    unique, inverse = np.unique(s, return_inverse=True)
    weight = np.bincount(inverse).astype(np.float64)
    mean = np.bincount(inverse, weights=y) / weight
    blocks: list[list[float]] = []  # [mean, weight, low score, high score]
    for value, w, score in zip(mean, weight, unique):
        blocks.append([value, w, score, score])
        while len(blocks) > 1 and blocks[-2][0] > blocks[-1][0]:
            b = blocks.pop()
            a = blocks[-1]
            a[0] = (a[0] * a[1] + b[0] * b[1]) / (a[1] + b[1])
            a[1] += b[1]
            a[3] = b[3]
    xs, ys = [], []
    for value, _, low, high in blocks:
        xs.extend([low] if low == high else [low, high])
        ys.extend([value] if low == high else [value, value])
    return np.array(xs), np.array(ys)


def fit_covariance_table(probabilities, errors, error_vectors=None, bins: int = 5
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Covariance table: (B,) increasing mean probability per equal-count bin and (B, 3, 3) rad^2, the mean
    outer product of the error vectors (N, 3) in the bin (PSD by construction); without vectors, isotropic with
    mean(errors^2) / 3 per axis. Bins whose mean probability repeats are merged."""
    p = np.asarray(probabilities, dtype=np.float64).reshape(-1)
    err = np.asarray(errors, dtype=np.float64).reshape(-1)
    if error_vectors is None:
        outer = (err**2 / 3.0)[:, None, None] * np.eye(3)
    else:
        v = np.asarray(error_vectors, dtype=np.float64).reshape(-1, 3)
        outer = np.einsum("ni,nj->nij", v, v)
    if len(p) == 0 or len(outer) != len(p):
        raise ValueError("fit_covariance_table: need as many error values as probabilities (N > 0)")
    merged: list[np.ndarray] = []
    for part in np.array_split(np.argsort(p, kind="stable"), min(int(bins), len(p))):
        if merged and np.mean(p[part]) <= np.mean(p[merged[-1]]) + 1e-12:
            merged[-1] = np.concatenate([merged[-1], part])  # equal probabilities: one table entry
        else:
            merged.append(part)
    centres = [float(np.mean(p[part])) for part in merged]
    matrices = [np.mean(outer[part], axis=0) for part in merged]
    return np.array(centres), np.array(matrices)


@dataclass(frozen=True)
class CalibrationData:
    """Held-out objects: features (N, F), errors (N,) rad, split (N,) str, feature_names (F,), error_vectors
    (N, 3) rad or None, group (N,) str or None. Rows without an estimate (NaN error, or a non-finite feature
    other than a NaN ``IMPUTED_FEATURES`` value) are dropped."""

    features: np.ndarray
    errors: np.ndarray
    split: np.ndarray
    feature_names: tuple[str, ...]
    error_vectors: np.ndarray | None = None
    group: np.ndarray | None = None
    dropped: int = 0
    error_kind: str = "plain"
    plain_errors: np.ndarray | None = None
    category: np.ndarray | None = None

    def subset(self, mask) -> CalibrationData:
        def pick(a):
            return None if a is None else a[mask]

        return CalibrationData(self.features[mask], self.errors[mask], self.split[mask], self.feature_names,
                               pick(self.error_vectors), pick(self.group), self.dropped, self.error_kind,
                               pick(self.plain_errors), pick(self.category))


def load_calibration_data(path, expected_features=FEATURE_NAMES) -> CalibrationData:
    """Read and check the .npz (see the module docstring); raises ValueError naming what is wrong.
    expected_features: the feature names the file must hold (None: any, e.g. candidate features appended by
    ``training.confidence_ablation``)."""
    with np.load(path, allow_pickle=False) as npz:
        missing = [k for k in ("features", "errors", "split", "feature_names") if k not in npz]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing} (need features, errors, split, feature_names)")
        arrays = {k: npz[k] for k in npz.files}
    features = np.asarray(arrays["features"], dtype=np.float64)
    n = len(arrays["errors"])
    names = tuple(str(s) for s in arrays["feature_names"])
    if features.shape != (n, len(names)) or len(arrays["split"]) != n:
        raise ValueError(f"{path}: features {features.shape} must be (N, F) with N = {n} errors and splits and "
                         f"F = {len(names)} feature names")
    if expected_features is not None and names != tuple(expected_features):
        raise ValueError(f"{path}: feature names {list(names)} differ from this code's {list(expected_features)}")
    vectors = arrays.get("error_vectors")
    if vectors is not None and np.shape(vectors) != (n, 3):
        raise ValueError(f"{path}: error_vectors must be (N, 3) = ({n}, 3) rad, got {np.shape(vectors)}")
    data = CalibrationData(features, np.asarray(arrays["errors"], dtype=np.float64),
                           np.asarray(arrays["split"]).astype(str), names,
                           None if vectors is None else np.asarray(vectors, dtype=np.float64),
                           None if "group" not in arrays else np.asarray(arrays["group"]).astype(str), 0,
                           str(arrays.get("error_kind", "plain")),
                           None if "plain_errors" not in arrays else np.asarray(arrays["plain_errors"], np.float64),
                           None if "category" not in arrays else np.asarray(arrays["category"]).astype(str))
    keep = np.isfinite(data.errors) & np.all(usable_features(features, names), axis=1)
    if data.error_vectors is not None:
        keep &= np.all(np.isfinite(data.error_vectors), axis=1)
    return CalibrationData(**{**data.subset(keep).__dict__, "dropped": int((~keep).sum())})


def usable_features(features, names) -> np.ndarray:
    """(N, F) bool: finite, or NaN in an ``IMPUTED_FEATURES`` column (no template: the model imputes it)."""
    x = np.asarray(features, dtype=np.float64)
    imputed = np.array([name in IMPUTED_FEATURES for name in names])
    return np.isfinite(x) | (np.isnan(x) & imputed[None, :])


def standardisation(features) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std (F,) of features (N, F) over their non-NaN values (an imputed column may hold NaN); a
    constant or all-NaN column gets std 1 (and mean 0 when all NaN): its weight stays 0 and harms nothing."""
    x = np.asarray(features, dtype=np.float64)
    present = ~np.isnan(x)
    count = np.maximum(present.sum(axis=0), 1)
    mean = np.where(present, x, 0.0).sum(axis=0) / count
    std = np.sqrt(np.where(present, (x - mean) ** 2, 0.0).sum(axis=0) / count)
    return mean, np.where(std > 1e-12, std, 1.0)


def fit_category_offsets(z, labels, categories, l2: float) -> tuple[np.ndarray, float, dict[str, float]]:
    """Logistic fit of standardised features z (N, F) plus one indicator per category: (weights (F,), bias,
    category -> logit offset). The offsets are centred (count-weighted mean 0, the mean moved into the bias), so
    a category absent from the fit gets the average prior unless ``fit_unseen_offset`` sets one."""
    names = sorted(set(categories))
    onehot = np.stack([np.asarray(categories) == name for name in names], axis=1).astype(np.float64)
    weights, bias = fit_logistic(np.column_stack([z, onehot]), labels, l2)
    raw = weights[z.shape[1]:]
    centre = float(onehot.mean(axis=0) @ raw)
    return weights[: z.shape[1]], bias + centre, {name: float(v - centre) for name, v in zip(names, raw)}


def base_logits(model: ConfidenceModel, features) -> np.ndarray:
    """(N,) logistic logits of features (N, F) without any category offset."""
    return ((model.impute(features) - model.mean) / model.std) @ model.weights + model.bias


def unseen_probability(model: ConfidenceModel, logits, offset) -> np.ndarray:
    """The model's probability for objects of an unseen category at base logits (no offset; any shape) and
    unseen offset(s) ``offset`` (broadcast against them), as ``ConfidenceModel.predict`` composes them:
    sigmoid(logit(table(sigmoid(z))) + offset) when ``unseen_offset_after_table``, else table(sigmoid(z + offset))."""
    if model.unseen_offset_after_table and len(model.isotonic_x):
        return model.shift_calibrated(calibrated_probability(model, logits), offset)
    return calibrated_probability(model, np.asarray(logits) + offset)


def fit_unseen_offset(model: ConfidenceModel, features, labels, span: float = 6.0, steps: int = 601) -> float:
    """The logit offset b that calibrates objects of categories the fit never saw: the minimum over a grid in
    [-span, span] of the Brier score of the model's probability for them (``unseen_probability``; z the logit
    without offsets) against labels (N,) bool (Brier, not log loss: the isotonic table may give 0 or 1)."""
    z = base_logits(model, features)
    y = np.asarray(labels, dtype=np.float64).reshape(-1)
    grid = np.linspace(-span, span, steps)
    p = unseen_probability(model, z[None, :], grid[:, None])
    return float(grid[np.argmin(np.mean((p - y) ** 2, axis=1))])


def calibrated_probability(model: ConfidenceModel, logits) -> np.ndarray:
    """The model's isotonic calibration (if any) of sigmoid(logits), any shape."""
    return model.calibrate(sigmoid(logits))


def leave_one_category_out_offsets(model: ConfidenceModel, unseen: CalibrationData) -> dict[str, float]:
    """Per category of the unseen-category fit objects: ``fit_unseen_offset`` on the other categories only, the
    honest offset for scoring held-out objects of that category (the shipped offset saw it)."""
    labels = unseen.errors < model.max_error
    return {name: fit_unseen_offset(model, unseen.features[unseen.category != name],
                                    labels[unseen.category != name])
            for name in sorted(set(unseen.category)) if np.any(unseen.category != name)}


def unseen_rows(data: CalibrationData, unseen_groups) -> np.ndarray:
    """(N,) bool: objects of the groups whose categories the model never trained on (e.g. novel)."""
    return np.zeros(len(data.errors), bool) if data.group is None else np.isin(data.group, list(unseen_groups))


def out_of_fold_probabilities(z, labels, categories, l2: float, folds: int, seed: int = 0) -> np.ndarray:
    """(N,) logistic probabilities of standardised features z (N, F), each from a fit (``fit_category_offsets``
    with categories (N,) str, else ``fit_logistic``) on the other ``folds`` - 1 seeded random folds; a category
    missing from a fold's fit gets the average prior."""
    labels = np.asarray(labels, dtype=bool)
    fold = np.random.default_rng(seed).permutation(len(labels)) % folds
    p = np.zeros(len(labels))
    for k in range(folds):
        fit, held = fold != k, fold == k
        if len(np.unique(labels[fit])) < 2:
            raise ValueError(f"cross-fit: fold {k} leaves a fit with one label only; use fewer folds (--cross-fit)")
        if categories is None:
            weights, bias = fit_logistic(z[fit], labels[fit], l2)
            offsets = np.zeros(int(held.sum()))
        else:
            weights, bias, table = fit_category_offsets(z[fit], labels[fit], np.asarray(categories)[fit], l2)
            offsets = np.array([table.get(c, 0.0) for c in np.asarray(categories)[held]])
        p[held] = sigmoid(z[held] @ weights + bias + offsets)
    return p


def fit_confidence_model(data: CalibrationData, l2: float = 1e-3, isotonic: bool = True, covariance_bins: int = 5,
                         max_error: float = DEFAULT_MAX_ERROR, category_prior: bool = True,
                         unseen_groups=UNSEEN_GROUPS, cross_fit: int = 5, cross_fit_seed: int = 0
                         ) -> ConfidenceModel:
    """Fit on ``train`` (logistic, with per-category offsets when ``category_prior`` and the data name
    categories) and ``calib`` (isotonic, covariance; ``train`` when absent). ``train`` / ``calib`` objects of
    ``unseen_groups`` (categories the network never trained on) stay out of those fits and set
    ``unseen_category_offset`` instead (``fit_unseen_offset``), when the category prior is fitted (else they
    join the main fit). Without ``calib`` objects and with ``cross_fit`` >= 2 the isotonic and covariance fits
    use ``out_of_fold_probabilities`` of ``train`` (``cross_fit`` folds, seeded by ``cross_fit_seed``)."""
    unseen = unseen_rows(data, unseen_groups) & (data.split != "test")
    if not (category_prior and data.category is not None and np.any(unseen)):
        unseen[:] = False  # without the prior there is no offset to fit: such objects join the main fit
    unseen_fit = data.subset(unseen)
    data = data.subset(~unseen)
    train = data.subset(data.split == "train")
    if len(train.errors) < 2 or len(np.unique(train.errors < max_error)) < 2:
        raise ValueError("fit_confidence_model: the train split needs objects both below and above max_error")
    calib = data.subset(data.split == "calib") if np.any(data.split == "calib") else train
    mean, std = standardisation(train.features)
    z, labels = np.nan_to_num((train.features - mean) / std, nan=0.0), train.errors < max_error  # NaN: imputed
    offsets: dict[str, float] = {}
    if category_prior and train.category is not None:
        weights, bias, offsets = fit_category_offsets(z, labels, train.category, l2)
    else:
        weights, bias = fit_logistic(z, labels, l2)
    raw = ConfidenceModel(data.feature_names, mean, std, weights, bias, [0.5], [np.zeros((3, 3))],
                          max_error=max_error, category_offsets=offsets)
    crossed = calib is train and cross_fit >= 2
    if crossed:
        raw_p = out_of_fold_probabilities(z, labels, train.category if offsets else None, l2, cross_fit,
                                          cross_fit_seed)
    else:
        raw_p = np.asarray(raw.logistic_probability(calib.features, _names(calib))).reshape(-1)
    iso_x, iso_y = fit_isotonic(raw_p, calib.errors < max_error) if isotonic else (np.zeros(0), np.zeros(0))
    calibrated = np.interp(raw_p, iso_x, iso_y) if isotonic else raw_p
    cov_p, cov_m = fit_covariance_table(calibrated, calib.errors, calib.error_vectors, covariance_bins)
    info = {"n_train": int(len(train.errors)), "n_calib": int(len(calib.errors)), "n_dropped": data.dropped,
            "calibrated_on": "calib" if calib is not train else ("train, cross-fitted" if crossed else "train"),
            "cross_fit_folds": cross_fit if crossed else 0, "l2": l2, "error": data.error_kind,
            # the out-of-fold AUROC of the fit objects: a less noisy figure than a small test split's
            "cross_fit_auroc": auroc(raw_p, labels) if crossed else None,
            "category_prior": bool(offsets), "n_unseen_fit": 0}
    model = ConfidenceModel(data.feature_names, mean, std, weights, bias, cov_p, cov_m, iso_x, iso_y, max_error,
                            info, offsets)
    if not offsets or len(unseen_fit.errors) == 0:
        return model
    info.update(n_unseen_fit=int(len(unseen_fit.errors)), unseen_fit_categories=sorted(set(unseen_fit.category)))
    # the table is fitted on seen categories only: the unseen offset acts after it (ConfidenceModel docstring)
    model = ConfidenceModel(**{**model.__dict__, "unseen_offset_after_table": True})
    offset = fit_unseen_offset(model, unseen_fit.features, unseen_fit.errors < max_error)
    return ConfidenceModel(**{**model.__dict__, "info": info, "unseen_category_offset": offset})


def _names(data: CalibrationData) -> list[str] | None:
    return None if data.category is None else list(data.category)


def evaluate_model(model: ConfidenceModel, data: CalibrationData, unseen_groups=UNSEEN_GROUPS
                   ) -> tuple[dict, np.ndarray, CalibrationData]:
    """Metrics on ``test`` (else ``calib``, else ``train``), overall and per group; also the evaluated
    objects' probabilities (M,) and the objects themselves. A group of ``unseen_groups`` also gets
    ``leave_one_category_out``: its metrics with each category's offset fitted without that category
    (``leave_one_category_out_offsets``), when the data hold the unseen-category fit objects."""
    split = next(s for s in ("test", "calib", "train") if np.any(data.split == s))
    held = data.subset(data.split == split)
    unseen_fit = data.subset((data.split != "test") & unseen_rows(data, unseen_groups))
    loco = {} if split != "test" or unseen_fit.category is None or not model.category_offsets else (
        leave_one_category_out_offsets(model, unseen_fit))
    p = np.asarray(model.predict(held.features, _names(held))).reshape(-1)
    report = {"evaluated_on": split, "error": held.error_kind}
    groups = [("all", np.ones(len(p), bool))]
    if held.group is not None:
        groups += [(f"group:{name}", held.group == name) for name in sorted(set(held.group))]
    for name, mask in groups:
        report[name] = confidence_metrics(p[mask], held.errors[mask], model.max_error)
        if held.plain_errors is not None and held.error_kind != "plain":
            # the same confidence scored against the plain error: what symmetric objects cost a plain reading
            report[name]["plain_label"] = {"positive_rate": float(np.mean(held.plain_errors[mask] < model.max_error)),
                                           "auroc": auroc(p[mask], held.plain_errors[mask] < model.max_error)}
        if held.error_vectors is not None:
            report[name]["covariance"] = covariance_check(model, p[mask], held.error_vectors[mask])
        if held.category is not None:
            report[name]["by_category"] = category_calibration(p[mask], held.errors[mask], held.category[mask],
                                                               model.max_error)
        if loco and name.removeprefix("group:") in unseen_groups:
            report[name]["leave_one_category_out"] = loco_metrics(model, held.subset(mask), loco)
    return report, p, held


def loco_metrics(model: ConfidenceModel, held: CalibrationData, offsets: dict[str, float]) -> dict:
    """ECE, AUROC and Acc at coverage of unseen-category objects with the leave-one-category-out offsets
    (objects of a category without one keep the model's offset), plus the offsets used."""
    offset = np.array([offsets.get(c, model.unseen_category_offset) for c in held.category])
    p = unseen_probability(model, base_logits(model, held.features), offset)
    metrics = confidence_metrics(p, held.errors, model.max_error)
    return {k: metrics[k] for k in ("n", "positive_rate", "ece", "ece_noise_floor", "auroc", "acc_at_coverage")} | {
        "offsets": offsets}


def covariance_check(model: ConfidenceModel, probabilities, error_vectors) -> dict:
    """Predicted against observed rotation covariance of a set: the mean of the model's covariance diagonal
    and the mean squared error vector per optical axis (x, y, z), rad^2."""
    predicted = np.mean([np.diag(model.rotation_covariance(q)) for q in probabilities], axis=0)
    return {"predicted_mean_diag_rad2": predicted.tolist(),
            "observed_mean_sq_rad2": np.mean(np.asarray(error_vectors) ** 2, axis=0).tolist()}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m training.calibrate", description=__doc__.split("\n\n")[0])
    parser.add_argument("--features", required=True, type=Path,
                        help=".npz with features, feature_names, errors (rad), split; optional error_vectors, group")
    parser.add_argument("--out", type=Path, default=None,
                        help="model JSON to write (e.g. model_confidence.json); needed unless --measure")
    parser.add_argument("--measure", type=Path, default=None,
                        help="measure this fitted model JSON on the .npz's held-out objects instead of fitting "
                             "(e.g. on a split the fit never saw)")
    parser.add_argument("--plot", type=Path, default=None,
                        help="reliability diagram PNG to write (plus <stem>_<group>.png per group)")
    parser.add_argument("--l2", type=float, default=1e-3, help="L2 weight of the logistic regression (default 1e-3)")
    parser.add_argument("--no-isotonic", action="store_true", help="skip the isotonic calibration step")
    parser.add_argument("--no-category-prior", action="store_true",
                        help="fit no per-category logit offsets (default: fit them when the .npz has category)")
    parser.add_argument("--covariance-bins", type=int, default=5, help="equal-count bins of the covariance table")
    parser.add_argument("--cross-fit", type=int, default=5,
                        help="without a calib split: fit the isotonic and covariance on out-of-fold probabilities "
                             "of this many folds of train (default 5; 0 or 1 = in-sample, the fit's own)")
    parser.add_argument("--cross-fit-seed", type=int, default=0, help="seed of the cross-fit's fold assignment")
    parser.add_argument("--max-error-deg", type=float, default=30.0, help="error bound of the probability (degrees)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.out is None and args.measure is None:
        parser.error("give --out (fit and write a model) or --measure MODEL.json (measure a fitted one)")
    if args.cross_fit < 0:
        parser.error(f"--cross-fit must be >= 0 folds (0 or 1 = in-sample), got {args.cross_fit}")
    try:
        data = load_calibration_data(args.features)
        model = ConfidenceModel.load(args.measure) if args.measure is not None else fit_confidence_model(
            data, args.l2, not args.no_isotonic, args.covariance_bins, math.radians(args.max_error_deg),
            not args.no_category_prior, cross_fit=args.cross_fit, cross_fit_seed=args.cross_fit_seed)
    except (OSError, ValueError) as error:
        print(f"calibrate: {error}", file=sys.stderr)
        return 2
    report, probabilities, held = evaluate_model(model, data)
    if args.measure is None:
        model = ConfidenceModel(**{**model.__dict__, "info": {**model.info, "metrics": report}})
        model.save(args.out)
    if args.plot is not None:
        from training.confidence_report import plot_groups

        for path in plot_groups(args.plot, probabilities, held, model.max_error, report["evaluated_on"]):
            print(f"calibrate: wrote {path}", file=sys.stderr)
    print(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
