"""A small Wavefront OBJ reader and writer: positions, polygon faces (fan-triangulated) and material colours.

Only what the mesh pipeline needs: ``v`` lines, ``f`` lines (``i``, ``i/t``, ``i//n``, ``i/t/n``, negative
indices), ``usemtl`` and the diffuse colour ``Kd`` of the ``mtllib`` file. Texture coordinates, normals and
everything else are ignored (the renderer computes flat normals and box-projected texture coordinates).
Coordinates keep the file's units and axes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

DEFAULT_COLOR = (0.7, 0.7, 0.7)


@dataclass(frozen=True)
class ObjMesh:
    """Triangles with a material per face: vertices (V, 3) float64, faces (F, 3) int64 (0-based),
    face_material (F,) int64 indexing ``materials``: ((name, (r, g, b) in [0, 1]), ...)."""

    vertices: np.ndarray
    faces: np.ndarray
    face_material: np.ndarray
    materials: tuple[tuple[str, tuple[float, float, float]], ...]

    def __post_init__(self) -> None:
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ValueError("OBJ mesh faces index vertices out of range")
        if len(self.face_material) != len(self.faces):
            raise ValueError("OBJ mesh needs one material index per face")

    def transformed(self, matrix: np.ndarray, offset=(0.0, 0.0, 0.0)) -> ObjMesh:
        """Vertices ``v @ matrix.T + offset``; a reflecting matrix (det < 0) flips the winding to keep it."""
        vertices = self.vertices @ np.asarray(matrix, dtype=np.float64).T + np.asarray(offset, dtype=np.float64)
        faces = self.faces[:, ::-1] if np.linalg.det(matrix) < 0 else self.faces
        return ObjMesh(vertices, faces, self.face_material, self.materials)

    def used_vertices(self) -> np.ndarray:
        """The vertices faces refer to (M, 3): stray unreferenced points must not widen the bounding box."""
        return self.vertices[np.unique(self.faces)] if self.faces.size else self.vertices[:0]


def read_mtl_colors(path: Path) -> dict[str, tuple[float, float, float]]:
    """``newmtl`` name -> ``Kd`` colour from an MTL file (missing Kd: DEFAULT_COLOR)."""
    colors: dict[str, tuple[float, float, float]] = {}
    name = None
    for line in Path(path).read_text(errors="replace").splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0] == "newmtl":
            name = " ".join(parts[1:])
            colors[name] = DEFAULT_COLOR
        elif len(parts) >= 4 and parts[0] == "Kd" and name is not None:
            colors[name] = tuple(float(np.clip(float(c), 0.0, 1.0)) for c in parts[1:4])
    return colors


def _face_indices(tokens: list[str], vertex_count: int, path: Path, line_no: int) -> list[int]:
    indices = []
    for token in tokens:
        i = int(token.split("/")[0])
        i = i - 1 if i > 0 else vertex_count + i
        if not 0 <= i < vertex_count:
            raise ValueError(f"{path}:{line_no}: face index {token} outside the {vertex_count} vertices so far")
        indices.append(i)
    return indices


def read_obj(path) -> ObjMesh:
    """Read an OBJ file (and its MTL colours when the mtllib file exists beside it)."""
    path = Path(path)
    vertices, faces, face_material = [], [], []
    names: list[str] = []
    colors: dict[str, tuple[float, float, float]] = {}
    current = -1
    for line_no, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v" and len(parts) >= 4:
            vertices.append([float(c) for c in parts[1:4]])
        elif parts[0] == "f" and len(parts) >= 4:
            ring = _face_indices(parts[1:], len(vertices), path, line_no)
            faces += [(ring[0], ring[k], ring[k + 1]) for k in range(1, len(ring) - 1)]
            face_material += [current] * (len(ring) - 2)
        elif parts[0] == "usemtl":
            name = " ".join(parts[1:])
            if name not in names:
                names.append(name)
            current = names.index(name)
        elif parts[0] == "mtllib" and (path.parent / " ".join(parts[1:])).exists():
            colors.update(read_mtl_colors(path.parent / " ".join(parts[1:])))
    if not faces:
        raise ValueError(f"{path}: no faces; is it an OBJ mesh?")
    if -1 in face_material:  # faces before any usemtl take a default material
        names.append("default")
        face_material = [len(names) - 1 if m < 0 else m for m in face_material]
    materials = tuple((n, colors.get(n, DEFAULT_COLOR)) for n in names)
    return ObjMesh(np.asarray(vertices, dtype=np.float64).reshape(-1, 3), np.asarray(faces, dtype=np.int64),
                   np.asarray(face_material, dtype=np.int64), materials)


def write_obj(path, mesh: ObjMesh) -> None:
    """Write ``mesh`` as OBJ with an MTL beside it (same stem) holding the material colours."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mtl = path.with_suffix(".mtl")
    mtl.write_text("".join(f"newmtl m{i}\nKd {r:.4f} {g:.4f} {b:.4f}\n\n"
                           for i, (_, (r, g, b)) in enumerate(mesh.materials)))
    lines = [f"mtllib {mtl.name}\n"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in mesh.vertices]
    for m in range(len(mesh.materials)):
        rows = mesh.faces[mesh.face_material == m] + 1
        if len(rows):
            lines.append(f"usemtl m{m}\n")
            lines += [f"f {a} {b} {c}\n" for a, b, c in rows]
    path.write_text("".join(lines))
