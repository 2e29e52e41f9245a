"""Object symmetry about the canonical up axis z, and the symmetry-aware rotation error (DESIGN.md).

A symmetry is one of: none; discrete k-fold (k = 2 or 4: the object looks the same after turning 2 pi / k about
its canonical z axis); continuous (a plain bottle, a round table). It may be visibility-dependent: ``broken_by``
names a feature (a bottle's label, a mug's handle) that breaks it; while that feature is visible in a view the
view has no symmetry (``effective``).

Rotations R map the canonical frame to the view frame (``geometry.rotation_from_viewpoint``), so an object that
is invariant under ``rot_z(phi)`` in its canonical frame has the equivalent rotations ``R @ rot_z(phi)``: the
same image, azimuth ``a - phi``. Text form (records, ONNX metadata, YAML): "none", "discrete:2", "discrete:4",
"continuous", optionally followed by "|broken_by=<feature>".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from starmap_ros.core.geometry import rot_z, rotation_error

KINDS = ("none", "discrete", "continuous")
DISCRETE_ORDERS = (2, 4)
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Symmetry:
    """kind: "none" | "discrete" | "continuous"; order: k for discrete (2 or 4), else 1 (none) / 0
    (continuous); broken_by: the feature whose visibility breaks the symmetry, or "" (always symmetric)."""

    kind: str = "none"
    order: int = 1
    broken_by: str = ""

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"symmetry kind {self.kind!r} unknown: use one of {KINDS}")
        expected = {"none": (1,), "discrete": DISCRETE_ORDERS, "continuous": (0,)}[self.kind]
        if self.order not in expected:
            raise ValueError(f"symmetry {self.kind!r} needs order in {expected}, got {self.order}")
        if "|" in self.broken_by or "=" in self.broken_by:
            raise ValueError(f"symmetry broken_by {self.broken_by!r} must not contain '|' or '='")

    @classmethod
    def discrete(cls, order: int, broken_by: str = "") -> Symmetry:
        return cls("discrete", int(order), broken_by)

    @classmethod
    def continuous(cls, broken_by: str = "") -> Symmetry:
        return cls("continuous", 0, broken_by)

    @property
    def is_symmetric(self) -> bool:
        return self.kind != "none"

    def effective(self, breaking_feature_visible: bool) -> Symmetry:
        """The symmetry of one view: none while ``broken_by`` is set and that feature is visible."""
        if self.broken_by and breaking_feature_visible:
            return NO_SYMMETRY
        return Symmetry(self.kind, self.order)

    def to_text(self) -> str:
        base = {"none": "none", "discrete": f"discrete:{self.order}", "continuous": "continuous"}[self.kind]
        return f"{base}|broken_by={self.broken_by}" if self.broken_by else base

    @classmethod
    def from_text(cls, text: str) -> Symmetry:
        """Parse the text form of the module doc; ValueError naming the text and the accepted forms."""
        base, _, extra = str(text).strip().partition("|")
        broken_by = ""
        if extra:
            key, _, value = extra.partition("=")
            if key != "broken_by" or not value:
                raise ValueError(f"symmetry {text!r}: expected '<kind>|broken_by=<feature>'")
            broken_by = value
        if base in ("none", "continuous"):
            return cls(base, 1 if base == "none" else 0, broken_by)
        kind, _, order = base.partition(":")
        if kind == "discrete" and order.isdigit():
            return cls("discrete", int(order), broken_by)
        raise ValueError(f"symmetry {text!r} unknown: use none, discrete:2, discrete:4 or continuous "
                         f"(optionally '|broken_by=<feature>')")


NO_SYMMETRY = Symmetry()


def equivalent_rotations(rotation: np.ndarray, symmetry: Symmetry) -> np.ndarray:
    """(k, 3, 3) rotations that give the same image as ``rotation`` (canonical -> view) under a discrete
    symmetry: ``R @ rot_z(2 pi j / k)``, j = 0..k-1; (1, 3, 3) for none. Continuous has no finite set: error."""
    if symmetry.kind == "continuous":
        raise ValueError("a continuous symmetry has infinitely many equivalent rotations: use "
                         "symmetry_aware_error or canonical_representative")
    k = symmetry.order if symmetry.kind == "discrete" else 1
    r = np.asarray(rotation, dtype=np.float64)
    return np.stack([r @ rot_z(2.0 * math.pi * j / k) for j in range(k)])


def up_axis_angle(rotation_a: np.ndarray, rotation_b: np.ndarray) -> float:
    """Angle (radians) between the canonical up axes of two canonical -> view rotations."""
    a = np.asarray(rotation_a, dtype=np.float64) @ _UP
    b = np.asarray(rotation_b, dtype=np.float64) @ _UP
    return float(math.acos(float(np.clip(a @ b, -1.0, 1.0))))


def symmetry_aware_error(rotation_pred: np.ndarray, rotation_gt: np.ndarray, symmetry: Symmetry) -> float:
    """Rotation error (radians) up to the symmetry: the geodesic error to the nearest equivalent of the ground
    truth (discrete), the angle between up axes (continuous), the plain geodesic error (none)."""
    if symmetry.kind == "continuous":
        return up_axis_angle(rotation_pred, rotation_gt)
    return min(rotation_error(rotation_pred, r) for r in equivalent_rotations(rotation_gt, symmetry))


def nearest_equivalent(rotation_pred: np.ndarray, rotation_gt: np.ndarray, symmetry: Symmetry) -> np.ndarray:
    """The equivalent (3, 3) of the ground truth ``rotation_gt`` nearest to ``rotation_pred`` (both canonical ->
    view or canonical -> optical): its geodesic error to the prediction is ``symmetry_aware_error``.

    Continuous: ``gt @ rot_z(phi)`` maximises tr(pred^T gt rot_z(phi)) = (M00 + M11) cos phi + (M01 - M10) sin phi
    + M22 with M = pred^T gt, at phi = atan2(M01 - M10, M00 + M11); discrete: the closest of the k equivalents."""
    pred = np.asarray(rotation_pred, dtype=np.float64)
    if symmetry.kind == "continuous":
        m = pred.T @ np.asarray(rotation_gt, dtype=np.float64)
        return np.asarray(rotation_gt, dtype=np.float64) @ rot_z(math.atan2(m[0, 1] - m[1, 0], m[0, 0] + m[1, 1]))
    candidates = equivalent_rotations(rotation_gt, symmetry)
    return candidates[int(np.argmin([rotation_error(pred, c) for c in candidates]))]


def _azimuth_offset(rotation: np.ndarray) -> float:
    """phi such that ``R @ rot_z(phi)`` brings the object's front (canonical -y) as close to the camera
    (view +z) as a turn about the canonical up axis can (the azimuth of the Pascal3D+ decomposition)."""
    r = np.asarray(rotation, dtype=np.float64)
    # d(phi) = rot_z(phi) @ (0, -1, 0) = (sin phi, -cos phi, 0); its view z is r20 sin(phi) - r21 cos(phi)
    # = A cos(phi) + B sin(phi) with A = -r21, B = r20, largest at phi = atan2(B, A).
    return float(math.atan2(r[2, 0], -r[2, 1]))


def canonical_representative(rotation: np.ndarray, symmetry: Symmetry) -> np.ndarray:
    """One representative of the rotation's equivalence class, the same for every equivalent input:
    continuous: the front turned toward the camera; discrete: the equivalent whose front faces the camera best
    (ties to the lowest j); none: the rotation itself."""
    r = np.asarray(rotation, dtype=np.float64)
    if symmetry.kind == "none":
        return r.copy()
    if symmetry.kind == "continuous":
        return r @ rot_z(_azimuth_offset(r))
    candidates = equivalent_rotations(r, symmetry)
    # front (canonical -y) toward the camera: the largest view-z component of R @ (0, -1, 0)
    facing = [-(c @ np.array([0.0, 1.0, 0.0]))[2] for c in candidates]
    return candidates[int(np.argmax(np.round(facing, 12)))]


def paired_errors(rotations_pred, rotations_gt, symmetries) -> tuple[np.ndarray, np.ndarray]:
    """Plain and symmetry-aware errors (radians) of N objects side by side, for the evaluation tables.

    rotations_pred: N (3, 3) rotations or None (no solution: NaN in both, a failure for ``rotation_metrics``);
    rotations_gt: N (3, 3); symmetries: N ``Symmetry`` or text forms (each view's effective symmetry).
    Returns (plain (N,), aware (N,)); aware <= plain wherever both are finite.
    """
    plain, aware = [], []
    for pred, gt, symmetry in zip(rotations_pred, rotations_gt, symmetries, strict=True):
        sym = symmetry if isinstance(symmetry, Symmetry) else Symmetry.from_text(symmetry)
        if pred is None:
            plain.append(np.nan)
            aware.append(np.nan)
            continue
        plain.append(rotation_error(pred, gt))
        aware.append(symmetry_aware_error(pred, gt, sym))
    return np.asarray(plain, dtype=np.float64), np.asarray(aware, dtype=np.float64)
