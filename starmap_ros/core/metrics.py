"""The paper's metrics: viewpoint MedErr / Acc@pi/6 / Acc@pi/18 and keypoint PCK@alpha.

Rotation errors are geodesic angles in radians (``geometry.rotation_error``). An object without an estimate
(no usable peaks) is a failure: it is passed as NaN and counts as an error of pi in every headline figure.
The paper's variant, which leaves failures out, is reported beside it under ``*_paper`` keys.

PCK@alpha: a ground-truth keypoint is correct when the prediction for it lies strictly closer than
``alpha * max(h, w)`` of the object's box, in original-image pixels.

Frame-to-frame jitter (issue 17, the temporal filter's figure): over consecutive frames where an object has
ground truth and an output in both, |angle(out_t, out_{t-1}) - angle(true_t, true_{t-1})|; its median in
degrees is the headline. ``frame_jitter`` is the one implementation (``training.filter_eval`` on rendered
sequences, ``starmap-bag eval`` on bags).
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence

import numpy as np

from starmap_ros.core.geometry import rotation_error

PI6 = np.pi / 6.0
PI18 = np.pi / 18.0


def _accuracy_block(err: np.ndarray) -> dict[str, float]:
    if err.size == 0:
        return {"med_err_deg": float("nan"), "acc_pi6": float("nan"), "acc_pi18": float("nan")}
    return {
        "med_err_deg": float(np.degrees(np.median(err))),
        "acc_pi6": float(np.mean(err <= PI6)),
        "acc_pi18": float(np.mean(err <= PI18)),
    }


def rotation_metrics(errors) -> dict[str, float]:
    """Metrics of (N,) rotation errors in radians, NaN marking a failure.

    Returns med_err_deg, acc_pi6, acc_pi18 (failures as error pi), med_err_deg_paper, acc_pi6_paper,
    acc_pi18_paper (failures left out), n and n_failed.
    """
    err = np.asarray(errors, dtype=np.float64).reshape(-1)
    failed = ~np.isfinite(err)
    headline = _accuracy_block(np.where(failed, np.pi, err))
    paper = {f"{key}_paper": value for key, value in _accuracy_block(err[~failed]).items()}
    return {**headline, **paper, "n": int(err.size), "n_failed": int(failed.sum())}


def _threshold(box_size, alpha: float) -> float:
    size = float(np.max(np.asarray(box_size, dtype=np.float64)))
    if not (np.isfinite(size) and size > 0):
        raise ValueError(f"PCK: box size must be positive, got {box_size}")
    return alpha * size


def pck_learned(pred_xy, pred_ids, pred_scores, gt_xy, gt_visible, box_size, alpha: float = 0.1
                ) -> tuple[int, int]:
    """PCK with learned identities: (correct, total) over the visible ground-truth keypoints.

    pred_xy (N, 2) image px, pred_ids (N,) template indices (-1 = none), pred_scores (N,); gt_xy (K, 2) image
    px, gt_visible (K,) bool, indexed like the template; box_size (h, w) or its max, image px. For each visible
    ground-truth keypoint k the highest-scoring prediction with id k is its answer; none means incorrect.
    """
    pred_xy = np.asarray(pred_xy, dtype=np.float64).reshape(-1, 2)
    pred_ids = np.asarray(pred_ids).reshape(-1)
    pred_scores = np.asarray(pred_scores, dtype=np.float64).reshape(-1)
    gt_xy = np.asarray(gt_xy, dtype=np.float64).reshape(-1, 2)
    visible = np.asarray(gt_visible, dtype=bool).reshape(-1)
    limit = _threshold(box_size, alpha)
    correct = 0
    for k in np.nonzero(visible)[0]:
        candidates = np.nonzero(pred_ids == k)[0]
        if candidates.size == 0:
            continue
        best = candidates[np.argmax(pred_scores[candidates])]
        correct += int(np.linalg.norm(pred_xy[best] - gt_xy[k]) < limit)
    return correct, int(visible.sum())


def pck_oracle(pred_xy, gt_xy, gt_visible, box_size, alpha: float = 0.1) -> tuple[int, int]:
    """PCK with oracle identities: (correct, total); a visible ground-truth keypoint is correct when its
    nearest prediction (any identity) is within the threshold. Inputs as in ``pck_learned``."""
    pred_xy = np.asarray(pred_xy, dtype=np.float64).reshape(-1, 2)
    gt_xy = np.asarray(gt_xy, dtype=np.float64).reshape(-1, 2)
    visible = np.asarray(gt_visible, dtype=bool).reshape(-1)
    limit = _threshold(box_size, alpha)
    if pred_xy.shape[0] == 0 or not visible.any():
        return 0, int(visible.sum())
    dist = np.linalg.norm(gt_xy[visible][:, None, :] - pred_xy[None, :, :], axis=2)
    return int(np.sum(dist.min(axis=1) < limit)), int(visible.sum())


def _finite_mean(values) -> float:
    """Mean of the finite values (None, NaN and inf left out); NaN when none is finite."""
    finite = [float(v) for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def category_mean(per_category: Mapping[str, Mapping[str, float]], keys: Sequence[str]) -> dict[str, float]:
    """The paper's "mean" column: for each of ``keys``, the unweighted mean over categories of that figure.

    per_category: category -> figures (e.g. ``rotation_metrics`` blocks). A category whose figure is NaN or
    None (no objects, no keypoints) is left out of that key's mean; NaN when no category has it.
    """
    return {key: _finite_mean(block[key] for block in per_category.values()) for key in keys}


def pck_table(counts: dict[str, tuple[int, int]]) -> dict[str, float]:
    """Per-category PCK from summed (correct, total) counts, plus "mean" over categories (paper Table 1)."""
    table = {cat: (c / t if t else float("nan")) for cat, (c, t) in sorted(counts.items())}
    table["mean"] = _finite_mean(table.values())
    return table


def frame_jitter(truth: Sequence[Mapping[Hashable, np.ndarray]],
                 outputs: Sequence[Mapping[Hashable, np.ndarray | None]]) -> np.ndarray:
    """Frame-to-frame orientation jitter in radians: (P,) values, one per consecutive pair of frames (t-1, t)
    and object k that has ground truth and an output in both.

    truth[t]: {object key: true rotation (3, 3)} of frame t; outputs[t]: {object key: output rotation (3, 3) or
    None (no estimate)}; both frames in one camera frame (e.g. optical), keys naming the same object in every
    frame. A value is |angle(out_t, out_{t-1}) - angle(true_t, true_{t-1})| (geodesic angles): the part of the
    output's change between frames that the object's true change does not explain, 0 for an exact output.
    """
    if len(truth) != len(outputs):
        raise ValueError(f"frame_jitter: {len(truth)} frames of truth but {len(outputs)} of outputs")
    values = []
    for t in range(1, len(truth)):
        for key, true in truth[t].items():
            before_true = truth[t - 1].get(key)
            found, before = outputs[t].get(key), outputs[t - 1].get(key)
            if before_true is None or found is None or before is None:
                continue
            values.append(abs(rotation_error(found, before) - rotation_error(true, before_true)))
    return np.asarray(values, dtype=np.float64)


def jitter_summary(jitter) -> dict[str, float]:
    """jitter_median_deg, jitter_mean_deg (NaN without pairs) and jitter_pairs of ``frame_jitter`` values
    (radians)."""
    values = np.degrees(np.asarray(jitter, dtype=np.float64).reshape(-1))
    if values.size == 0:
        return {"jitter_median_deg": float("nan"), "jitter_mean_deg": float("nan"), "jitter_pairs": 0}
    return {"jitter_median_deg": float(np.median(values)), "jitter_mean_deg": float(np.mean(values)),
            "jitter_pairs": int(values.size)}
