"""Closed triangle meshes for the procedural parts: boxes, cylinders / frusta, spheres and convex hulls.

Every mesh is closed and its triangles are wound counter-clockwise seen from outside (right-hand normal points
out), which the renderer's back-face handling and the flat shading rely on. Coordinates are in the units of
the object being built (they are normalised later, see ``categories.normalise``); shapes carry no colour:
a ``Part`` pairs a mesh with its material.

Keypoints are not stored here: the category builders take them from the same numbers they build the parts
from (a box corner, a cylinder's cap centre), so they lie on the surface by construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull


@dataclass(frozen=True)
class Mesh:
    """A closed triangle mesh: vertices (V, 3) float64, faces (F, 3) int64, outward counter-clockwise."""

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"mesh needs vertices (V, 3) and faces (F, 3), got {v.shape} and {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("mesh faces index vertices out of range")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    def transformed(self, scale: float = 1.0, offset=(0.0, 0.0, 0.0)) -> Mesh:
        """The mesh with vertices ``scale * v + offset`` (scale > 0 keeps the winding)."""
        return Mesh(self.vertices * scale + np.asarray(offset, dtype=np.float64), self.faces)

    def triangles(self) -> np.ndarray:
        """Triangle corners (F, 3, 3)."""
        return self.vertices[self.faces]

    def face_normals(self) -> np.ndarray:
        """Unit outward normals (F, 3); degenerate triangles get (0, 0, 1)."""
        t = self.triangles()
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.where(length > 1e-12, n / np.maximum(length, 1e-12), np.array([0.0, 0.0, 1.0]))


@dataclass(frozen=True)
class Material:
    """Surface look: base colour RGB in [0, 1], texture index into the renderer's pool, texture scale."""

    color: tuple[float, float, float]
    texture: int = 0
    texture_scale: float = 1.0


@dataclass(frozen=True)
class Part:
    """A named mesh with a material; ``name`` is for debugging and tests (e.g. "seat", "leg_front_left")."""

    name: str
    mesh: Mesh
    material: Material


def box(center, size, rotation=None) -> Mesh:
    """Box with full side lengths ``size`` (3,) centred at ``center`` (3,), optionally rotated (3, 3)."""
    half = np.asarray(size, dtype=np.float64) / 2.0
    if np.any(half <= 0):
        raise ValueError(f"box size must be positive, got {size}")
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    corners = signs * half
    if rotation is not None:
        corners = corners @ np.asarray(rotation, dtype=np.float64).T
    corners = corners + np.asarray(center, dtype=np.float64)
    # Corner index = 4 * (x > 0) + 2 * (y > 0) + (z > 0); each quad counter-clockwise from outside.
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = [tri for a, b, c, d in quads for tri in ((a, b, c), (a, c, d))]
    return Mesh(corners, np.array(faces))


def box_corner(center, size, sx: int, sy: int, sz: int) -> np.ndarray:
    """The corner of an axis-aligned ``box(center, size)`` on the side of signs (sx, sy, sz) in {-1, 0, 1}.

    A 0 sign gives the middle of that axis, so (0, -1, 1) is the middle of the top front edge.
    """
    half = np.asarray(size, dtype=np.float64) / 2
    return np.asarray(center, dtype=np.float64) + np.array([sx, sy, sz]) * half


def _frame_for_axis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (u, v) with (u, v, axis) a right-handed orthonormal frame."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def cylinder(p0, p1, radius: float, radius1: float | None = None, segments: int = 12) -> Mesh:
    """Capped cylinder (or frustum with end radius ``radius1``) from point ``p0`` to ``p1``.

    ``segments`` sides; the first rim vertex lies along the frame's u axis (see ``_frame_for_axis``).
    """
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    length = np.linalg.norm(p1 - p0)
    r1 = radius if radius1 is None else radius1
    if length <= 0 or radius <= 0 or r1 < 0 or segments < 3:
        raise ValueError(f"cylinder needs p0 != p1, radius > 0 and segments >= 3 "
                         f"(got length {length}, radius {radius}, segments {segments})")
    axis = (p1 - p0) / length
    u, v = _frame_for_axis(axis)
    angles = 2 * np.pi * np.arange(segments) / segments
    ring = np.cos(angles)[:, None] * u + np.sin(angles)[:, None] * v
    bottom = p0 + radius * ring
    top = p1 + max(r1, 1e-6) * ring
    vertices = np.vstack([bottom, top, p0, p1])
    n = segments
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, n + j), (i, n + j, n + i)]  # side, outward
        faces.append((2 * n, j, i))  # bottom cap faces -axis
        faces.append((2 * n + 1, n + i, n + j))  # top cap faces +axis
    return Mesh(vertices, np.array(faces))


def convex_hull(points) -> Mesh:
    """The convex hull of (N, 3) points as a mesh with outward counter-clockwise faces."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) < 4:
        raise ValueError(f"convex_hull needs at least 4 points, got {len(pts)}")
    hull = ConvexHull(pts)
    faces = hull.simplices.copy()
    centroid = pts[hull.vertices].mean(axis=0)
    tri = pts[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.sum(normal * (tri[:, 0] - centroid), axis=1) < 0
    faces[inward] = faces[inward][:, ::-1]
    return Mesh(pts, faces)


def sphere(center, radius, segments: int = 10) -> Mesh:
    """Low-polygon ellipsoid: ``radius`` is a scalar or (3,) semi-axes; ``segments`` around the equator."""
    rings = max(3, segments // 2)
    theta = np.pi * (np.arange(1, rings) / rings)
    phi = 2 * np.pi * np.arange(segments) / segments
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    body = np.stack([st * np.cos(phi), st * np.sin(phi), np.broadcast_to(ct, (rings - 1, segments))], axis=-1)
    unit = np.vstack([[0.0, 0.0, 1.0], body.reshape(-1, 3), [0.0, 0.0, -1.0]])
    return convex_hull(unit * np.asarray(radius, dtype=np.float64) + np.asarray(center, dtype=np.float64))


def merge(meshes: list[Mesh]) -> Mesh:
    """One mesh holding all triangles of ``meshes`` (they may intersect; the z-buffer sorts it out)."""
    if not meshes:
        raise ValueError("merge needs at least one mesh")
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    return Mesh(np.vstack([m.vertices for m in meshes]),
                np.vstack([m.faces + off for m, off in zip(meshes, offsets)]))
