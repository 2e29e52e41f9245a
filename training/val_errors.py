"""Validation-time rotation errors of a batch: plain and symmetry-aware, side by side (``training.engine``).

Batches are ``training.dataset.StarMapDataset`` dicts: rotation (N, 3, 3) canonical -> view frame, optional
viewpoint_valid (N,) and symmetry_order (N,) (1 none, k discrete, 0 continuous: the view's effective symmetry).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from starmap_ros.core.symmetry import Symmetry, paired_errors
from starmap_ros.core.viewpoint import estimate_rotation


def _numpy(value: Any) -> np.ndarray:
    return value.detach().cpu().numpy() if torch.is_tensor(value) else np.asarray(value)


def _order_symmetry(order: int) -> Symmetry:
    """The Symmetry of a dataset item's ``symmetry_order`` (1 none, k discrete, 0 continuous)."""
    return Symmetry.continuous() if order == 0 else Symmetry.discrete(order) if order > 1 else Symmetry()


def batch_error_pairs(outputs: torch.Tensor, batch: dict[str, Any], threshold: float = 0.05, method: str = "depth"
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Plain and symmetry-aware rotation errors (radians, NaN = no solution) of a batch's last-stack outputs
    (N, 5, G, G), decoded by ``starmap_ros`` without category information, up to each item's
    ``symmetry_order`` (none when absent). Items with ``viewpoint_valid`` False are left out."""
    outputs = outputs.detach().float().cpu().numpy()
    rotations = _numpy(batch["rotation"]).astype(np.float64)
    valid = _numpy(batch["viewpoint_valid"]).astype(bool) if "viewpoint_valid" in batch else np.ones(len(outputs), bool)
    orders = _numpy(batch["symmetry_order"]).astype(int) if "symmetry_order" in batch else np.ones(len(outputs), int)
    estimates = [estimate_rotation(o, threshold=threshold, method=method) for o in outputs[valid]]
    return paired_errors(estimates, rotations[valid], [_order_symmetry(int(k)) for k in orders[valid]])


def batch_rotation_errors(
    outputs: torch.Tensor, batch: dict[str, Any], threshold: float = 0.05, method: str = "depth"
) -> list[float]:
    """The plain errors of ``batch_error_pairs`` as a list."""
    return batch_error_pairs(outputs, batch, threshold, method)[0].tolist()
