"""How well the regressed channels match the ground truth at the ground-truth keypoint cells (numpy only).

The viewpoint is solved from the canview (canonical xyz, object units, largest side 1) and depth (crop-side
units) read at the starmap peaks, so these two are what the rotation error depends on once the peaks are
right. Per split the evaluation reports, for canview x, y, z and depth: the RMSE, the ground truth's standard
deviation (the RMSE of predicting the mean) and the Pearson correlation of prediction and truth. A correlation
near 0 says the network has not learned that coordinate (e.g. the lateral axis x when it cannot tell the
object's front from its back); near 1 says it has.
"""

from __future__ import annotations

from typing import Any

import numpy as np

CHANNEL_NAMES = ("canview_x", "canview_y", "canview_z", "depth")


def channel_samples(output: np.ndarray, target: np.ndarray, mask: np.ndarray) -> dict[str, list[list[float]]]:
    """Ground truth and prediction of channels 1-4 at the cells the target wrote.

    output, target, mask: (5, G, G) in ``starmap_ros.runtime.model_spec.CHANNELS`` order (mask 1 where a keypoint's
    values are written). Returns {"gt": (K, 4), "pred": (K, 4)} as lists; depth is NaN where the mask has no
    depth (unannotated viewpoint).
    """
    cells = mask[1] > 0
    gt = target[1:5][:, cells].T.astype(np.float64)
    pred = output[1:5][:, cells].T.astype(np.float64)
    no_depth = mask[4][cells] <= 0
    gt[no_depth, 3] = np.nan
    pred[no_depth, 3] = np.nan
    return {"gt": gt.tolist(), "pred": pred.tolist()}


def _stats(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    keep = np.isfinite(gt) & np.isfinite(pred)
    gt, pred = gt[keep], pred[keep]
    if gt.size < 2:
        return {"n": int(gt.size), "rmse": float("nan"), "gt_std": float("nan"), "correlation": float("nan")}
    spread = float(np.std(gt))
    both = spread > 0 and float(np.std(pred)) > 0
    return {
        "n": int(gt.size),
        "rmse": float(np.sqrt(np.mean((pred - gt) ** 2))),
        "gt_std": spread,
        "correlation": float(np.corrcoef(gt, pred)[0, 1]) if both else float("nan"),
    }


def channel_error_summary(objects: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """RMSE, ground-truth std and correlation per channel over all keypoint cells of ``objects``.

    Each object carries ``channels`` as written by :func:`channel_samples`.
    """
    rows_gt = [np.asarray(o["channels"]["gt"], dtype=np.float64).reshape(-1, 4) for o in objects]
    rows_pred = [np.asarray(o["channels"]["pred"], dtype=np.float64).reshape(-1, 4) for o in objects]
    gt = np.concatenate(rows_gt) if rows_gt else np.zeros((0, 4))
    pred = np.concatenate(rows_pred) if rows_pred else np.zeros((0, 4))
    return {name: _stats(gt[:, i], pred[:, i]) for i, name in enumerate(CHANNEL_NAMES)}
