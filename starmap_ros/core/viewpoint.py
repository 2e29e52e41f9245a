"""Viewpoint from decoded keypoints: the closed-form alignment of canonical points to view-frame points.

Two solvers, both returning the rotation from the canonical frame to the view frame (x right, y up, z toward
the camera):

- ``"depth"`` (the paper's DepthMap row): the weighted similarity transform (Umeyama) from the canview points
  q_i to the lifted points p_i = (u, v, d), weights = peak scores, then refined with the depth residual
  down-weighted (``core.depth_refine``: ``depth_weight`` < 1, within ``refine_max_deg`` of the closed-form
  rotation; ``depth_weight=1`` is the paper's closed-form fit alone).
- ``"pnp"`` (the paper's weak-perspective PnP row): depth is ignored; the 2-D points (u, v) are explained as a
  scaled orthographic projection s * P @ R @ q + t, P = first two rows. The 2x3 semi-orthogonal block is the
  weighted orthogonal Procrustes solution (SVD) and the third row is the cross product, so R is proper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .decode import Keypoints, decode
from .depth_refine import (
    DEPTH_WEIGHT,
    REFINE_MAX_DEG,
    check_refine_settings,
    exp_so3_batch,
    refine_from_moments,
    segment_sums,
    skew_rows,
)

METHODS = ("depth", "pnp")


@dataclass(frozen=True)
class ViewpointSolution:
    """A solved viewpoint: rotation (3, 3) canonical -> view frame, scale, translation (3,), crop-side units.

    residual: weighted RMS alignment error in crop-side units; num_keypoints: points used.
    """

    rotation: np.ndarray
    scale: float
    translation: np.ndarray
    residual: float
    num_keypoints: int
    method: str


def _weighted_rms(residuals: np.ndarray, weights: np.ndarray) -> float:
    w = weights / weights.sum()
    return float(np.sqrt(w @ np.sum(residuals**2, axis=1)))


def _initial_pnp_block(q_c: np.ndarray, p_c: np.ndarray, w: np.ndarray) -> np.ndarray:
    """2x3 block with orthonormal rows: the affine fit's nearest, else the Procrustes solution."""
    sw = np.sqrt(w)[:, None]
    affine, _, rank, _ = np.linalg.lstsq(q_c * sw, p_c * sw, rcond=None)
    m = affine if rank == 3 else (q_c * w[:, None]).T @ p_c
    # Maximise trace(B M) over 2x3 B with orthonormal rows, M (3x2): B = V U^T from M = U S V^T.
    u, _, vt = np.linalg.svd(m, full_matrices=False)
    return (u @ vt).T


def _solve_pnp(canview: np.ndarray, points_2d: np.ndarray, weights: np.ndarray,
               iterations: int = 15) -> ViewpointSolution:
    w = weights / weights.sum()
    q_c = canview - w @ canview
    p_c = points_2d - w @ points_2d
    q_sing = np.linalg.svd(q_c * np.sqrt(w)[:, None], compute_uv=False)
    if q_sing[1] <= 1e-9 * max(q_sing[0], 1e-300):
        raise ValueError("pnp: canonical points are degenerate (coincident or collinear)")
    block = _initial_pnp_block(q_c, p_c, w)
    rotation = np.vstack([block, np.cross(block[0], block[1])])
    proj = q_c @ block.T
    scale = float(np.sum(w[:, None] * proj * p_c) / max(np.sum(w[:, None] * proj**2), 1e-300))
    # Gauss-Newton on (rotation increment, scale) for the weighted reprojection error; centring removes t.
    for _ in range(iterations):
        rq = q_c @ rotation.T
        residual = p_c - scale * rq[:, :2]
        jac_rot = scale * skew_rows(rq)[:, :2, :]
        jac = np.concatenate([jac_rot, rq[:, :2, None]], axis=2).reshape(-1, 4)
        ww = np.repeat(w, 2)
        step = np.linalg.lstsq(jac * np.sqrt(ww)[:, None], residual.reshape(-1) * np.sqrt(ww), rcond=None)[0]
        rotation = exp_so3_batch(-step[None, :3])[0] @ rotation
        scale += float(step[3])
        if np.linalg.norm(step) < 1e-12:
            break
    u, _, vt = np.linalg.svd(rotation)
    rotation = u @ vt
    t2 = w @ points_2d - scale * (w @ canview) @ rotation[:2].T
    residuals = points_2d - (scale * canview @ rotation[:2].T + t2)
    translation = np.array([t2[0], t2[1], 0.0])
    return ViewpointSolution(rotation, scale, translation, _weighted_rms(residuals, weights), len(weights), "pnp")


def solve_pnp_points(canview: np.ndarray, points_2d: np.ndarray, weights: np.ndarray) -> ViewpointSolution:
    """The scaled-orthographic (2D) solution of canonical points (N, 3) against image-plane points (N, 2) of the
    view frame (crop-side units), weights (N,) > 0: the "pnp" method without a ``Keypoints`` object. Raises
    ValueError for degenerate (coincident or collinear) canonical points."""
    return _solve_pnp(np.asarray(canview, dtype=np.float64), np.asarray(points_2d, dtype=np.float64),
                      np.asarray(weights, dtype=np.float64))


def _check_method(method: str, depth_weight: float, refine_max_deg: float) -> None:
    if method not in METHODS:
        raise ValueError(f"viewpoint method must be one of {METHODS}, got {method!r}")
    check_refine_settings(depth_weight, refine_max_deg)


def solve_viewpoint(keypoints: Keypoints, method: str = "depth", min_keypoints: int = 3,
                    depth_weight: float = DEPTH_WEIGHT, refine_max_deg: float = REFINE_MAX_DEG
                    ) -> ViewpointSolution | None:
    """Solve the viewpoint from decoded keypoints, or None when it is not determined.

    None when fewer than ``max(3, min_keypoints)`` keypoints with finite values and positive scores remain, or
    when the canonical points are degenerate (coincident or collinear). depth_weight, refine_max_deg (degrees):
    the depth solver's refinement (``core.depth_refine``; ignored by "pnp"). Raises ValueError for an unknown
    ``method`` (one of ``METHODS``) or a refinement setting out of range.
    """
    _check_method(method, depth_weight, refine_max_deg)
    usable = _usable(keypoints)
    if int(usable.sum()) < max(3, int(min_keypoints)):
        return None
    canview = keypoints.canview[usable]
    points = keypoints.points[usable]
    weights = keypoints.scores[usable].astype(np.float64)
    try:
        if method == "depth":
            return _solve_depth_batch(canview, points, weights, np.array([len(weights)]), depth_weight,
                                      refine_max_deg)[0]
        return _solve_pnp(canview, points[:, :2], weights)
    except ValueError:
        return None


def _usable(keypoints: Keypoints) -> np.ndarray:
    return (np.isfinite(keypoints.scores) & (keypoints.scores > 0)
            & np.all(np.isfinite(keypoints.canview), axis=1) & np.all(np.isfinite(keypoints.points), axis=1))


def _solve_depth_batch(canview: np.ndarray, points: np.ndarray, weights: np.ndarray, counts: np.ndarray,
                       depth_weight: float, refine_max_deg: float) -> list[ViewpointSolution | None]:
    """Umeyama for many objects at once, then the refinement (``core.depth_refine``) of the non-degenerate ones;
    rows of the (M, 3) arrays are grouped by object (``counts``)."""
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    owner = np.repeat(np.arange(len(counts)), counts)
    w = weights / segment_sums(weights, starts)[owner]
    mu_q = segment_sums(canview * w[:, None], starts)
    mu_p = segment_sums(points * w[:, None], starts)
    q_c, p_c = canview - mu_q[owner], points - mu_p[owner]
    cov_q = segment_sums(np.einsum("ni,nj->nij", q_c * w[:, None], q_c), starts)
    cov = segment_sums(np.einsum("ni,nj->nij", p_c * w[:, None], q_c), starts)
    var_q = np.trace(cov_q, axis1=1, axis2=2)
    eig_q = np.linalg.eigvalsh(cov_q)  # ascending; rank < 2 (coincident or collinear) is degenerate
    u, sing, vt = np.linalg.svd(cov)
    d = np.ones((len(counts), 3))
    d[np.linalg.det(u) * np.linalg.det(vt) < 0, 2] = -1.0
    rotation = np.einsum("mij,mj,mjk->mik", u, d, vt)
    scale = (sing * d).sum(axis=1) / np.maximum(var_q, 1e-300)
    # eigenvalues carry rounding of about 1e-16 of the largest: below 1e-14 of it the points are collinear
    degenerate = (var_q <= 1e-18) | (eig_q[:, 1] <= 1e-14 * np.maximum(eig_q[:, 2], 1e-300))
    solved = ~degenerate
    translation = mu_p - scale[:, None] * np.einsum("mij,mj->mi", rotation, mu_q)
    if solved.any():  # the refinement starts from the moments the closed-form fit already has
        p2 = segment_sums(w[:, None] * p_c**2, starts)
        moments = (cov_q[solved], cov[solved], p2[solved])
        rotation[solved], scale[solved], translation[solved], _ = refine_from_moments(
            moments, mu_q[solved], mu_p[solved], rotation[solved], scale[solved], depth_weight, refine_max_deg)
    fitted = scale[owner, None] * np.einsum("nij,nj->ni", rotation[owner], canview) + translation[owner]
    rms = np.sqrt(segment_sums(w * np.sum((points - fitted) ** 2, axis=1), starts))
    return [None if degenerate[m] else
            ViewpointSolution(rotation[m], float(scale[m]), translation[m], float(rms[m]), int(counts[m]), "depth")
            for m in range(len(counts))]


def solve_viewpoints(keypoints_list: list[Keypoints], method: str = "depth", min_keypoints: int = 3,
                     depth_weight: float = DEPTH_WEIGHT, refine_max_deg: float = REFINE_MAX_DEG
                     ) -> list[ViewpointSolution | None]:
    """``solve_viewpoint`` for many objects; the depth solve runs vectorised over all of them at once.

    Same results as ``[solve_viewpoint(k, method, min_keypoints, depth_weight, refine_max_deg) for k in
    keypoints_list]`` up to rounding.
    """
    _check_method(method, depth_weight, refine_max_deg)
    if method != "depth":
        return [solve_viewpoint(k, method, min_keypoints) for k in keypoints_list]
    masks = [_usable(k) for k in keypoints_list]
    solvable = [m for m, mask in enumerate(masks) if int(mask.sum()) >= max(3, int(min_keypoints))]
    results: list[ViewpointSolution | None] = [None] * len(keypoints_list)
    if not solvable:
        return results
    pick = [keypoints_list[m].subset(masks[m]) for m in solvable]
    solutions = _solve_depth_batch(np.concatenate([k.canview for k in pick]), np.concatenate([k.points for k in pick]),
                                   np.concatenate([k.scores for k in pick]).astype(np.float64),
                                   np.array([len(k) for k in pick]), depth_weight, refine_max_deg)
    for m, solution in zip(solvable, solutions):
        results[m] = solution
    return results


def estimate_rotation(output: np.ndarray, threshold: float = 0.05, method: str = "depth",
                      min_keypoints: int = 3, depth_weight: float = DEPTH_WEIGHT,
                      refine_max_deg: float = REFINE_MAX_DEG) -> np.ndarray | None:
    """View-frame rotation (3, 3) from one crop's (5, H, W) output, or None (see ``solve_viewpoint``).

    The output grid size is read from the array (64 x 64 in the paper; smaller presets work the same).
    """
    solution = solve_viewpoint(decode(output, threshold), method=method, min_keypoints=min_keypoints,
                               depth_weight=depth_weight, refine_max_deg=refine_max_deg)
    return None if solution is None else solution.rotation
