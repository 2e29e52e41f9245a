"""Metrics of a probability of "orientation error < max_error": reliability bins and expected calibration error
(equal-count bins), the ECE a perfectly calibrated predictor would show on a set this size, AUROC (rank-based,
ties at mid-rank), and accuracy of the most confident fraction of objects (coverage). Errors are rotation errors in
radians; probabilities are in [0, 1]. Plain numpy, used by ``training.calibrate`` (the fit) and
``training.confidence_report`` (the evaluation report's tables).
"""

from __future__ import annotations

import math

import numpy as np

from starmap_ros.core.confidence import DEFAULT_MAX_ERROR

COVERAGES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def reliability_bins(probabilities, labels, bins: int = 10) -> list[dict]:
    """Equal-count bins of the predicted probability (sorted, split into ``bins`` near-equal parts): per bin
    mean_confidence, accuracy (fraction of positives), count, low and high probability."""
    p = np.asarray(probabilities, dtype=np.float64).reshape(-1)
    y = np.asarray(labels, dtype=np.float64).reshape(-1)
    if p.shape != y.shape or p.size == 0:
        raise ValueError("reliability_bins: need probabilities and labels of the same length (N > 0)")
    return [{"mean_confidence": float(p[part].mean()), "accuracy": float(y[part].mean()), "count": int(len(part)),
             "low": float(p[part].min()), "high": float(p[part].max())}
            for part in equal_count_bins(p, bins)]


def equal_count_bins(probabilities: np.ndarray, bins: int) -> list[np.ndarray]:
    """Index arrays of ``bins`` near-equal parts of the (N,) probabilities in sorted order (fewer when N < bins)."""
    return np.array_split(np.argsort(probabilities, kind="stable"), min(int(bins), probabilities.size))


def expected_calibration_error(probabilities, labels, bins: int = 10) -> float:
    """ECE over equal-count bins: sum over bins of count / N * |accuracy - mean confidence|."""
    table = reliability_bins(probabilities, labels, bins)
    total = sum(b["count"] for b in table)
    return float(sum(b["count"] / total * abs(b["accuracy"] - b["mean_confidence"]) for b in table))


def ece_noise_floor(probabilities, bins: int = 10, draws: int = 200, seed: int = 0) -> float:
    """The mean ECE of a perfectly calibrated predictor with these probabilities and this many objects: labels
    drawn as Bernoulli(p), ``draws`` times (seeded), scored with ``expected_calibration_error``'s equal-count
    bins. An ECE near this floor is within the sampling noise of a calibrated model on a set this small."""
    p = np.asarray(probabilities, dtype=np.float64).reshape(-1)
    if p.size == 0 or not np.all((p >= 0) & (p <= 1)):
        raise ValueError("ece_noise_floor: need N > 0 probabilities in [0, 1]")
    parts = equal_count_bins(p, bins)
    labels = np.random.default_rng(seed).random((int(draws), p.size)) < p  # (draws, N)
    gaps = [len(part) / p.size * np.abs(labels[:, part].mean(axis=1) - p[part].mean()) for part in parts]
    return float(np.mean(np.sum(gaps, axis=0)))


def average_ranks(values) -> np.ndarray:
    """1-based ranks of (N,) values, ties sharing their mean rank."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    order = np.argsort(v, kind="stable")
    sorted_v = v[order]
    starts = np.flatnonzero(np.concatenate([[True], sorted_v[1:] != sorted_v[:-1]]))
    ends = np.concatenate([starts[1:], [len(v)]])
    ranks = np.empty(len(v))
    for start, end in zip(starts, ends):
        ranks[order[start:end]] = (start + 1 + end) / 2.0
    return ranks


def auroc(scores, labels) -> float:
    """Area under the ROC curve of scores for binary labels: the probability that a random positive scores
    above a random negative, ties counting one half (Mann-Whitney U from mid-ranks). NaN without both classes."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1).astype(bool)
    n_pos, n_neg = int(y.sum()), int((~y).sum())
    if s.shape != y.shape:
        raise ValueError(f"auroc: {s.size} scores but {y.size} labels")
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    ranks = average_ranks(s)
    return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def accuracy_at_coverage(confidence, errors, coverages=COVERAGES, max_error: float = DEFAULT_MAX_ERROR
                         ) -> np.ndarray:
    """Acc@max_error (error <= bound) of the ceil(c * N) most confident objects, per coverage c in (0, 1]."""
    conf = np.asarray(confidence, dtype=np.float64).reshape(-1)
    err = np.asarray(errors, dtype=np.float64).reshape(-1)
    correct = (err <= max_error)[np.argsort(-conf, kind="stable")]
    out = []
    for c in coverages:
        if not 0 < c <= 1:
            raise ValueError(f"accuracy_at_coverage: coverages must be in (0, 1], got {c}")
        out.append(float(correct[: max(1, math.ceil(c * len(err)))].mean()) if len(err) else float("nan"))
    return np.array(out)


def confidence_metrics(probabilities, errors, max_error: float = DEFAULT_MAX_ERROR, bins: int = 10) -> dict:
    """n, positive_rate, ece (equal-count bins), ece_noise_floor (``ece_noise_floor``), auroc, acc_at_coverage
    {coverage: Acc} and the reliability bins (``reliability_bins``) of one set."""
    p = np.asarray(probabilities, dtype=np.float64)
    labels = np.asarray(errors) < max_error
    acc = accuracy_at_coverage(p, errors, COVERAGES, max_error)
    return {"n": int(p.size), "positive_rate": float(labels.mean()), "ece": expected_calibration_error(p, labels, bins),
            "ece_bins": f"{bins} equal-count", "ece_noise_floor": ece_noise_floor(p, bins), "auroc": auroc(p, labels),
            "acc_at_coverage": {f"{c:.1f}": float(a) for c, a in zip(COVERAGES, acc)},
            "reliability": reliability_bins(p, labels, bins)}


def category_calibration(probabilities, errors, categories, max_error: float = DEFAULT_MAX_ERROR) -> dict:
    """Per category: n, mean confidence and the observed rate of error < max_error (errors (N,) rad): where a
    set's miscalibration comes from (one category over-confident, another under-), which one ECE hides."""
    p, labels, categories = np.asarray(probabilities, float), np.asarray(errors) < max_error, np.asarray(categories)
    return {str(name): {"n": int(np.sum(categories == name)),
                        "mean_confidence": float(p[categories == name].mean()),
                        "positive_rate": float(labels[categories == name].mean())}
            for name in sorted(set(categories.tolist()))}
