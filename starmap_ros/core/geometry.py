"""Rotations, viewpoints and the weighted similarity transform: the conventions of DESIGN.md in one place.

Frames:

- canonical (CanView) frame: the object's CAD frame, z up, front toward -y (the camera at azimuth 0 sits on -y),
  x the object's left-right axis, centred, largest bounding-box side 1;
- view frame V: x right, y up, z toward the camera;
- ROS optical frame (REP 103): x right, y down, z forward, i.e. ``VIEW_TO_OPTICAL @ p_view``.

Angles are radians. The viewpoint (azimuth a, elevation e, in-plane theta) follows Pascal3D+, and the rotation
from the canonical to the view frame is ``R = Rz(theta) @ Rx(e - pi/2) @ Rz(-a)``.
"""

from __future__ import annotations

import numpy as np

VIEW_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


def rot_x(angle: float) -> np.ndarray:
    """Right-handed rotation about x by ``angle`` radians, (3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_z(angle: float) -> np.ndarray:
    """Right-handed rotation about z by ``angle`` radians, (3, 3)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_from_viewpoint(azimuth: float, elevation: float, theta: float) -> np.ndarray:
    """Rotation (3, 3) from the canonical frame to the view frame for a Pascal3D+ viewpoint in radians."""
    return rot_z(theta) @ rot_x(elevation - np.pi / 2.0) @ rot_z(-azimuth)


def viewpoint_from_rotation(rotation: np.ndarray) -> tuple[float, float, float]:
    """Inverse of ``rotation_from_viewpoint``: (azimuth, elevation, theta) in radians.

    With R = Rz(theta) Rx(e - pi/2) Rz(-a), the last row of R is (cos e sin a, -cos e cos a, sin e) and the last
    column is (-sin theta cos e, cos theta cos e, sin e). Azimuth and theta are therefore well defined only
    away from the gimbal poles e = +-pi/2 (camera straight above or below), where only a + theta (or a - theta)
    is observable; there this returns theta = 0 and puts the whole in-plane angle into the azimuth. Azimuth is
    returned in [0, 2 pi), theta in (-pi, pi], elevation in [-pi/2, pi/2].
    """
    r = np.asarray(rotation, dtype=np.float64)
    elevation = float(np.arctan2(r[2, 2], np.hypot(r[2, 0], r[2, 1])))
    if np.hypot(r[2, 0], r[2, 1]) < 1e-9:
        # At the pole R = Rz(theta) Rx(+-0 or pi) Rz(-a): only the combined in-plane angle is observable.
        azimuth = float(np.arctan2(r[1, 0], r[0, 0]) * (-1.0 if elevation > 0 else 1.0))
        return azimuth % (2 * np.pi), elevation, 0.0
    azimuth = float(np.arctan2(r[2, 0], -r[2, 1]))
    theta = float(np.arctan2(-r[0, 2], r[1, 2]))
    return azimuth % (2 * np.pi), elevation, theta


def rotation_error(rotation_pred: np.ndarray, rotation_gt: np.ndarray) -> float:
    """Geodesic angle in radians between two rotations: ||logm(R_pred^T R_gt)||_F / sqrt(2), in [0, pi]."""
    relative = np.asarray(rotation_pred, dtype=np.float64).T @ np.asarray(rotation_gt, dtype=np.float64)
    cos_angle = (np.trace(relative) - 1.0) / 2.0
    # atan2 of sin and cos keeps full precision near 0, where arccos(1 - eps) loses half the digits.
    axis = np.array([relative[2, 1] - relative[1, 2], relative[0, 2] - relative[2, 0],
                     relative[1, 0] - relative[0, 1]])
    sin_angle = np.linalg.norm(axis) / 2.0
    return float(np.arctan2(sin_angle, cos_angle))


def _validate_point_sets(src: np.ndarray, dst: np.ndarray, weights) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.ndim != 2 or src.shape[1] != 3 or dst.shape != src.shape:
        raise ValueError(f"similarity_transform: src and dst must both be (N, 3); got {src.shape} and {dst.shape}")
    n = src.shape[0]
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape[0] != n:
        raise ValueError(f"similarity_transform: {n} points but {w.shape[0]} weights")
    if n < 3:
        raise ValueError(f"similarity_transform: needs at least 3 points, got {n}")
    if not (np.all(np.isfinite(src)) and np.all(np.isfinite(dst)) and np.all(np.isfinite(w))):
        raise ValueError("similarity_transform: points and weights must be finite (drop NaN/inf points first)")
    if np.any(w < 0) or w.sum() <= 0:
        raise ValueError("similarity_transform: weights must be non-negative with a positive sum")
    return src, dst, w / w.sum()


def similarity_transform(src, dst, weights=None) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted least-squares similarity (scale, R, t) with dst ~ scale * R @ src + t (Umeyama 1991).

    src, dst: (N, 3), N >= 3; weights: (N,) non-negative (e.g. peak scores) or None for uniform. The rotation
    is always proper (det = +1): a reflection that would fit better is replaced by the best rotation. Raises
    ValueError when the weighted source points are degenerate (all coincident or collinear), where no
    rotation is determined.
    """
    src, dst, w = _validate_point_sets(src, dst, weights)
    mu_src = w @ src
    mu_dst = w @ dst
    src_c = src - mu_src
    dst_c = dst - mu_dst
    var_src = float(w @ np.sum(src_c**2, axis=1))
    cov = (dst_c * w[:, None]).T @ src_c
    u, sing, vt = np.linalg.svd(cov)
    scale_ref = max(var_src, 1e-300)
    # Rank < 2 of the source spread (coincident or collinear points) leaves a rotation about the line free.
    src_sing = np.linalg.svd(src_c * np.sqrt(w)[:, None], compute_uv=False)
    if var_src <= 1e-18 or src_sing[1] <= 1e-9 * max(src_sing[0], 1e-300):
        raise ValueError("similarity_transform: source points are degenerate (coincident or collinear)")
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2] = -1.0
    rotation = u @ np.diag(d) @ vt
    scale = float((sing * d).sum() / scale_ref)
    translation = mu_dst - scale * rotation @ mu_src
    return scale, rotation, translation


def view_to_optical(rotation: np.ndarray) -> np.ndarray:
    """Object orientation in the ROS optical frame from its view-frame rotation: diag(1, -1, -1) @ R."""
    return VIEW_TO_OPTICAL @ np.asarray(rotation, dtype=np.float64)


def optical_to_view(rotation: np.ndarray) -> np.ndarray:
    """Inverse of ``view_to_optical`` (the matrix diag(1, -1, -1) is its own inverse)."""
    return VIEW_TO_OPTICAL @ np.asarray(rotation, dtype=np.float64)


def quaternion_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), geometry_msgs order, of a rotation matrix; w >= 0 (Shepperd's method)."""
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"quaternion_from_matrix: need a finite (3, 3) rotation, got shape {r.shape}")
    trace = np.trace(r)
    candidates = np.array([trace, r[0, 0], r[1, 1], r[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(max(1.0 + trace, 1e-300))
        q = np.array([(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s])
    else:
        i = k - 1
        j, m = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + r[i, i] - r[j, j] - r[m, m], 1e-300))
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (r[j, i] + r[i, j]) / s
        q[m] = (r[m, i] + r[i, m]) / s
        q[3] = (r[m, j] - r[j, m]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def matrix_from_quaternion(quaternion) -> np.ndarray:
    """Rotation matrix (3, 3) from a quaternion (x, y, z, w); the quaternion is normalised first."""
    q = np.asarray(quaternion, dtype=np.float64).reshape(4)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"matrix_from_quaternion: not a usable quaternion: {q.tolist()}")
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def skew(vector) -> np.ndarray:
    """Cross-product matrix (3, 3) of a 3-vector: ``skew(a) @ b == np.cross(a, b)``."""
    x, y, z = np.asarray(vector, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(rotation_vector) -> np.ndarray:
    """Rotation matrix (3, 3) of a rotation vector (axis * angle, radians), Rodrigues' formula.

    Exactly the identity for the zero vector; a Taylor form keeps full precision for tiny angles.
    """
    omega = np.asarray(rotation_vector, dtype=np.float64).reshape(-1)
    if omega.shape != (3,) or not np.all(np.isfinite(omega)):
        raise ValueError(f"so3_exp: need a finite 3-vector (radians), got {omega.tolist()}")
    angle = float(np.linalg.norm(omega))
    k = skew(omega)
    if angle < 1e-8:
        return np.eye(3) + k + 0.5 * k @ k
    return np.eye(3) + (np.sin(angle) / angle) * k + ((1.0 - np.cos(angle)) / angle**2) * k @ k


def so3_log(rotation) -> np.ndarray:
    """Rotation vector (3,) (axis * angle, angle in [0, pi] radians) of a rotation matrix (3, 3).

    Inverse of ``so3_exp``; its norm is the geodesic angle of ``rotation_error(I, rotation)``. Near pi the
    axis comes from the symmetric part (the antisymmetric part vanishes there), its sign from what is left.
    """
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape != (3, 3) or not np.all(np.isfinite(r)):
        raise ValueError(f"so3_log: need a finite (3, 3) rotation, got shape {r.shape}")
    vee = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])  # sin(angle) * axis
    sin_angle = float(np.linalg.norm(vee))
    cos_angle = (np.trace(r) - 1.0) / 2.0
    angle = float(np.arctan2(sin_angle, cos_angle))
    if angle < 1e-8:
        return vee  # angle / sin(angle) = 1 to double precision
    if angle < np.pi - 1e-4:
        return vee * (angle / sin_angle)
    # (R + R^T) / 2 - cos(angle) I = (1 - cos(angle)) n n^T: take its largest column as the axis.
    outer = (0.5 * (r + r.T) - cos_angle * np.eye(3)) / (1.0 - cos_angle)
    column = int(np.argmax(np.diag(outer)))
    axis = outer[:, column] / np.sqrt(max(outer[column, column], 1e-300))
    if axis @ vee < 0:
        axis = -axis
    return axis * angle
