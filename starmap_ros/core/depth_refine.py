"""The depth solver's refinement: the similarity fit again, with the depth residual down-weighted.

The closed-form fit (Umeyama, ``geometry.similarity_transform``) weighs the three view-frame axes alike, but the
network's depth channel is much noisier than the peak positions (u, v): in crop-side units its error at the
keypoints is several times theirs. The refinement minimises, per object,

    sum_i w_i * (r_ix^2 + r_iy^2 + depth_weight * r_iz^2),   r_i = p_i - (s R q_i + t),

(w_i: the peak scores, normalised; p_i = (u, v, d) crop-side units; q_i canonical units) by damped
Gauss-Newton (Levenberg-Marquardt) on (R, s) from the closed-form solution. t is the weighted centroid
difference, optimal for any per-axis weights that are the same for all points. depth_weight 1 is the closed-form
fit itself (no refinement); 0 would be the weak-perspective (pnp) objective, which leaves the sign of depth to the
starting point.

Trust region: a refined rotation more than ``max_deg`` degrees from the closed-form one is not taken (the object
keeps the closed-form answer): a safety net for a model whose canonical coordinates are poor, where the
down-weighted depth no longer pins the rotation. With the damped steps below it changed nothing beyond the noise
on the held-out renders, so it is off (180) by default. The defaults (``DEPTH_WEIGHT``, ``REFINE_MAX_DEG``) were
chosen on held-out renders by ``python -m training.solver_grid`` (``make solver-grid``; docs/solver.md), not on
the test splits.

All arrays hold many objects at once: rows of the (M, 3) point arrays are grouped by object (``counts``).
"""

from __future__ import annotations

import numpy as np

DEPTH_WEIGHT = 0.3  # weight of the depth residual relative to u and v (1: the closed-form fit, no refinement)
REFINE_MAX_DEG = 180.0  # degrees a refined rotation may move from the closed-form one (0: no refinement; 180: any)
ITERATIONS = 10  # at most; objects stop once their steps are below TOLERANCE
TOLERANCE = 1e-4  # radians of rotation and crop-side units per canonical unit of scale


def check_refine_settings(depth_weight: float, max_deg: float) -> None:
    """ValueError naming the setting unless 0 < depth_weight <= 1 and 0 <= max_deg <= 180 (degrees)."""
    if not (np.isfinite(depth_weight) and 0.0 < depth_weight <= 1.0):
        raise ValueError(f"depth_weight must be in (0, 1] (1: the closed-form depth fit), got {depth_weight!r}")
    if not (np.isfinite(max_deg) and 0.0 <= max_deg <= 180.0):
        raise ValueError(f"refine_max_deg must be in [0, 180] degrees (0: no refinement), got {max_deg!r}")


def segment_sums(values: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Sums of consecutive row segments beginning at ``starts`` (all segments non-empty)."""
    return np.add.reduceat(values, starts, axis=0)


def skew_rows(v: np.ndarray) -> np.ndarray:
    """(N, 3) vectors -> (N, 3, 3) cross-product matrices."""
    # filled in place rather than stacked: this runs in every step of the pnp fit and every rotation update
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def exp_so3_batch(omega: np.ndarray) -> np.ndarray:
    """Rotation matrices (M, 3, 3) of rotation vectors (M, 3) in radians (Rodrigues' formula)."""
    angle = np.linalg.norm(omega, axis=1)
    safe = np.where(angle > 1e-15, angle, 1.0)
    k = skew_rows(omega / safe[:, None])
    sin = np.where(angle > 1e-15, np.sin(angle), 0.0)[:, None, None]
    cos = np.where(angle > 1e-15, 1.0 - np.cos(angle), 0.0)[:, None, None]
    return np.eye(3)[None] + sin * k + cos * (k @ k)


def rotation_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Geodesic angles (M,) in radians between rotations a (M, 3, 3) and b (M, 3, 3)."""
    trace = np.einsum("mij,mij->m", a, b)
    return np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0))


def _nearest_rotations(m: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(m)
    d = np.ones((len(m), 3))
    d[np.linalg.det(u) * np.linalg.det(vt) < 0, 2] = -1.0
    return np.einsum("mij,mj,mjk->mik", u, d, vt)


_GENERATORS = np.array([[[0, 0, 0], [0, 0, -1], [0, 1, 0]],   # E_m = skew(e_m): skew(u) = sum_m u_m E_m
                        [[0, 0, 1], [0, 0, 0], [-1, 0, 0]],
                        [[0, -1, 0], [1, 0, 0], [0, 0, 0]]], dtype=np.float64)


def _moment_tensors(axis_weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """T (3, 3, 3, 3), V (3, 3, 3) with sum_i w_i skew(u_i)^T A skew(u_i) = sum_mn U_mn T[:, :, m, n] and
    sum_i w_i skew(u_i)^T A x_i = sum_mn X_nm V[:, m, n] for U = sum_i w_i u_i u_i^T, X = sum_i w_i x_i u_i^T;
    A = diag(axis_weight)."""
    a = np.diag(axis_weight)
    t = np.einsum("mlj,lk,nkq->jqmn", _GENERATORS, a, _GENERATORS)  # (E_m^T A E_n)[j, q]
    v = np.einsum("mlj,ln->jmn", _GENERATORS, a)  # (E_m^T A e_n)[j]
    return t, v


def _cost(p2, u, k, scale, axis_weight):
    """Per object: sum_i w_i r_i^T A r_i from the moments (r_i = p_i - s R q_i, centred)."""
    diag_k = np.diagonal(k, axis1=1, axis2=2) @ axis_weight
    diag_u = np.diagonal(u, axis1=1, axis2=2) @ axis_weight
    return p2 @ axis_weight - 2.0 * scale * diag_k + scale**2 * diag_u


def _levenberg_marquardt(moments, rotation, scale, depth_weight):
    """(rotation, scale) minimising the module docstring's objective, from the per-object weighted moments
    (Q = sum w q q^T, C = sum w p q^T, P2 = sum w p_l^2 per axis, centred): Gauss-Newton steps damped per object
    (Levenberg-Marquardt), a step kept only where it lowers that object's cost, each object until its step is
    below ``TOLERANCE`` or for ``ITERATIONS`` steps. Undamped Gauss-Newton oscillates on some objects: with depth
    down-weighted, rotations about the image axes are weakly determined (the pnp solver's depth ambiguity).
    Everything is 3 x 3 per object, whatever the number of keypoints."""
    q, c, p2 = moments
    axis_weight = np.array([1.0, 1.0, depth_weight])
    t, v = _moment_tensors(axis_weight)
    # as matrices on the flattened moments: h_rr = U : T, h_rs = U : V, the gradient's K^T : V
    t_flat, v_flat = t.reshape(9, 9).T, v.reshape(3, 9).T
    v_flat_transposed = np.swapaxes(v, 1, 2).reshape(3, 9).T
    damping = np.full(len(scale), 1e-3)
    active = np.ones(len(scale), dtype=bool)

    def moments_at(r):
        return r @ q @ np.swapaxes(r, 1, 2), c @ np.swapaxes(r, 1, 2)  # U = R Q R^T, K = sum w p u^T = C R^T

    u, k = moments_at(rotation)
    cost = _cost(p2, u, k, scale, axis_weight)
    for _ in range(ITERATIONS):
        # J_i = [s skew(u_i), u_i], residual r_i = p_i - s u_i: the normal equations from the moments
        u_flat = u.reshape(-1, 9)
        h_rr = scale[:, None, None] ** 2 * (u_flat @ t_flat).reshape(-1, 3, 3)
        h_rs = scale[:, None] * (u_flat @ v_flat)
        h_ss = np.diagonal(u, axis1=1, axis2=2) @ axis_weight
        g_rot = scale[:, None] * (k.reshape(-1, 9) @ v_flat_transposed - h_rs)
        g_s = np.diagonal(k, axis1=1, axis2=2) @ axis_weight - scale * h_ss
        normal = np.concatenate([np.concatenate([h_rr, h_rs[:, :, None]], axis=2),
                                 np.concatenate([h_rs, h_ss[:, None]], axis=1)[:, None, :]], axis=1)
        diagonal = np.einsum("mii->mi", normal) * (1.0 + 1e-12) + 1e-300
        step = np.linalg.solve(normal + (damping[:, None] * diagonal)[:, :, None] * np.eye(4),
                               np.concatenate([g_rot, g_s[:, None]], axis=1)[:, :, None])[:, :, 0]
        # r + J d = residual after the update exp(-d_rot) R, s + d_s; the step solves J d = r
        trial_rotation = exp_so3_batch(-step[:, :3]) @ rotation
        trial_scale = scale + step[:, 3]
        trial_u, trial_k = moments_at(trial_rotation)
        trial_cost = _cost(p2, trial_u, trial_k, trial_scale, axis_weight)
        better = active & (trial_cost < cost)
        rotation = np.where(better[:, None, None], trial_rotation, rotation)
        scale, cost = np.where(better, trial_scale, scale), np.where(better, trial_cost, cost)
        u, k = np.where(better[:, None, None], trial_u, u), np.where(better[:, None, None], trial_k, k)
        damping = np.where(better, damping / 3.0, damping * 4.0)
        # an object stops on its own small step, so its answer does not depend on the others in the batch
        active &= ~np.all(np.abs(step) < TOLERANCE, axis=1)
        if not active.any():
            break
    return _nearest_rotations(rotation), scale


def refine_similarity(canview: np.ndarray, points: np.ndarray, weights: np.ndarray, counts: np.ndarray,
                      rotation: np.ndarray, scale: np.ndarray, depth_weight: float = DEPTH_WEIGHT,
                      max_deg: float = REFINE_MAX_DEG) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Refined (rotation (M, 3, 3), scale (M,), translation (M, 3), refined (M,) bool) of M closed-form fits.

    canview (N, 3) canonical units, points (N, 3) view frame crop-side units, weights (N,) > 0, counts (M,):
    the objects' rows in order; rotation (M, 3, 3) and scale (M,): the closed-form solutions (canonical ->
    view). Objects whose refined rotation moves more than ``max_deg`` degrees, or whose scale would not stay
    positive, keep the closed-form rotation and scale (refined False). depth_weight 1 or max_deg 0 refines
    nothing; the translation is then the closed-form one.
    """
    check_refine_settings(depth_weight, max_deg)
    counts = np.asarray(counts)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    owner = np.repeat(np.arange(len(counts)), counts)
    w = weights / segment_sums(weights, starts)[owner]
    mu_q, mu_p = segment_sums(canview * w[:, None], starts), segment_sums(points * w[:, None], starts)
    q_c, p_c = canview - mu_q[owner], points - mu_p[owner]
    moments = (segment_sums(np.einsum("n,ni,nj->nij", w, q_c, q_c), starts),
               segment_sums(np.einsum("n,ni,nj->nij", w, p_c, q_c), starts),
               segment_sums(w[:, None] * p_c**2, starts))
    return refine_from_moments(moments, mu_q, mu_p, rotation, scale, depth_weight, max_deg)


def refine_from_moments(moments, mu_q: np.ndarray, mu_p: np.ndarray, rotation: np.ndarray, scale: np.ndarray,
                        depth_weight: float = DEPTH_WEIGHT, max_deg: float = REFINE_MAX_DEG
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``refine_similarity`` from the objects' weighted moments, for a caller that has them already (the closed-
    form solve): moments = (Q (M, 3, 3) = sum w q q^T, C (M, 3, 3) = sum w p q^T, P2 (M, 3) = sum w p_l^2 per axis),
    centred, weights normalised per object; mu_q, mu_p (M, 3): the weighted centroids."""
    check_refine_settings(depth_weight, max_deg)
    refined = np.zeros(len(scale), dtype=bool)
    if depth_weight < 1.0 and max_deg > 0.0 and len(scale):
        new_rotation, new_scale = _levenberg_marquardt(moments, rotation, np.asarray(scale, dtype=np.float64),
                                                       depth_weight)
        refined = (rotation_angles(new_rotation, rotation) <= np.deg2rad(max_deg)) & (new_scale > 0)
        rotation = np.where(refined[:, None, None], new_rotation, rotation)
        scale = np.where(refined, new_scale, scale)
    translation = mu_p - scale[:, None] * np.einsum("mij,mj->mi", rotation, mu_q)
    return rotation, scale, translation, refined
