"""A mesh in its file frame to the canonical frame (DESIGN.md): z up, front toward -y, centred, largest side 1.

The rotation comes from the table's two labelled file axes: ``up`` becomes +z and ``front`` (the direction the
object's front faces) becomes -y, so x = y cross z completes a right-handed frame (the object's own left is +x).
Then the bounding box of the vertices the faces use is centred at the origin and its largest side scaled to 1.
"""

from __future__ import annotations

import numpy as np

from training.meshes.objfile import ObjMesh

_UNIT = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}


def axis_vector(axis: str) -> np.ndarray:
    """The unit vector (3,) of an axis label "+x", "-y", ...; ValueError for anything else."""
    if axis not in _UNIT:
        raise ValueError(f"axis {axis!r} unknown: use one of {sorted(_UNIT)}")
    return np.asarray(_UNIT[axis], dtype=np.float64)


def canonical_rotation(up: str, front: str) -> np.ndarray:
    """Rotation (3, 3), det +1, mapping file-frame vectors to canonical ones: up -> +z, front -> -y."""
    z_axis, y_axis = axis_vector(up), -axis_vector(front)
    if abs(float(z_axis @ y_axis)) > 0.5:
        raise ValueError(f"up {up} and front {front} must be perpendicular axes")
    return np.stack([np.cross(y_axis, z_axis), y_axis, z_axis])  # rows: canonical x, y, z in the file frame


def normalise_mesh(mesh: ObjMesh, up: str, front: str) -> ObjMesh:
    """The mesh rotated to the canonical frame, its bounding box centred and its largest side 1."""
    rotated = mesh.transformed(canonical_rotation(up, front))
    used = rotated.used_vertices()
    lo, hi = used.min(axis=0), used.max(axis=0)
    extent = float(np.max(hi - lo))
    if not np.isfinite(extent) or extent <= 0:
        raise ValueError("mesh has a degenerate bounding box; cannot normalise it")
    return rotated.transformed(np.eye(3) / extent, -(lo + hi) / 2.0 / extent)
