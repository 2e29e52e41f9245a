"""Mesh files to OBJ with Debian's ``assimp`` (assimp-utils); scene files split into one OBJ per object.

Single-object formats (AC3D ``.ac`` / ``.acc``, ``.3ds``, ...) go through ``assimp export in out.obj``; OBJ
files are read as they are. Scenes (MORSE ``.blend`` props and rooms) go through ``assimp export -fassjson``,
which keeps the node tree: every top-level node with meshes is one object, its children's meshes included with
their node transforms (assimp's row-major 4 x 4 matrices), in the file's units and axes. Child nodes named like
helper objects (``HELPER_SUFFIXES``: bounding boxes used for physics) are dropped.

A single-object file with helper objects to drop (``drop``: case-insensitive ``fnmatch`` patterns of node
names, e.g. FlightGear's spinning-propeller discs) takes the JSON route too, flattened into one mesh without
the matching nodes and their children. That route also keeps materials apart by index: the OBJ route merges
AC3D materials that share a name (one F/A-18 file defines "ac3dmat16" twice, black and white).
"""

from __future__ import annotations

import fnmatch
import json
import shutil
import subprocess
import tempfile
from pathlib import Path

import cv2
import numpy as np

from training.meshes.objfile import DEFAULT_COLOR, ObjMesh, read_obj

HELPER_SUFFIXES = ("_bb",)
INSTALL_HINT = "install Debian's assimp-utils (apt-get install -y assimp-utils)"


def assimp_binary() -> str:
    """Path of the ``assimp`` command line tool; RuntimeError with the install hint when missing."""
    path = shutil.which("assimp")
    if path is None:
        raise RuntimeError(f"the assimp command is missing: {INSTALL_HINT}")
    return path


def _run_assimp(args: list[str], source: Path) -> None:
    result = subprocess.run([assimp_binary(), *args], capture_output=True, text=True, timeout=300)
    if result.returncode != 0:
        raise RuntimeError(f"assimp could not convert {source}: {result.stderr.strip()[-400:]}")


def texture_color(path: Path) -> tuple[float, float, float] | None:
    """The mean RGB colour in [0, 1] of an image file cv2 can read (PNG, JPEG), or None."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR) if path.exists() else None
    if image is None:
        return None
    return tuple(float(c) / 255.0 for c in image.reshape(-1, 3).mean(axis=0)[::-1])


def convert_single(path, drop: tuple[str, ...] = ()) -> ObjMesh:
    """One object file as an ObjMesh (file units and axes), without the nodes whose names match ``drop``. A
    default-coloured OBJ takes the mean colour of a ``diffuse.png`` beside it (Red Eclipse models keep their
    colour only in that texture)."""
    path = Path(path)
    if drop and path.suffix.lower() != ".obj":
        return scene_mesh(_scene_json(path), drop)
    if path.suffix.lower() == ".obj":
        mesh = read_obj(path)
        color = texture_color(path.parent / "diffuse.png") or texture_color(path.parent.parent / "diffuse.png")
        if color is not None and all(c == DEFAULT_COLOR for _, c in mesh.materials):
            mesh = ObjMesh(mesh.vertices, mesh.faces, mesh.face_material,
                           tuple((n, color) for n, _ in mesh.materials))
        return mesh
    with tempfile.TemporaryDirectory(prefix="starmap_assimp_") as tmp:
        out = Path(tmp) / "mesh.obj"
        _run_assimp(["export", str(path), str(out)], path)
        return read_obj(out)


def _material_colors(scene: dict) -> list[tuple[float, float, float]]:
    colors = []
    for material in scene.get("materials", []):
        props = {p["key"]: p["value"] for p in material.get("properties", [])}
        rgb = props.get("$clr.diffuse", DEFAULT_COLOR)
        colors.append(tuple(float(np.clip(c, 0.0, 1.0)) for c in list(rgb)[:3]))
    return colors


def _is_helper(name: str, drop: tuple[str, ...]) -> bool:
    """Whether a node is a helper: a scene child named ``*_bb`` or a name matching a ``drop`` pattern."""
    lowered = name.lower()
    return name.endswith(HELPER_SUFFIXES) or any(fnmatch.fnmatchcase(lowered, p.lower()) for p in drop)


def _collect(node: dict, parent: np.ndarray, scene: dict, out: list, drop: tuple[str, ...] = ()) -> None:
    """Append (vertices in the scene frame, triangles, material index) of ``node`` and its non-helper
    children (``_is_helper``)."""
    transform = parent @ np.asarray(node["transformation"], dtype=np.float64).reshape(4, 4)
    for index in node.get("meshes", []):
        mesh = scene["meshes"][index]
        vertices = np.asarray(mesh["vertices"], dtype=np.float64).reshape(-1, 3)
        vertices = vertices @ transform[:3, :3].T + transform[:3, 3]
        tris = [(f[0], f[k], f[k + 1]) for f in mesh["faces"] if len(f) >= 3 for k in range(1, len(f) - 1)]
        if tris:
            out.append((vertices, np.asarray(tris, dtype=np.int64), int(mesh["materialindex"])))
    for child in node.get("children", []):
        if not _is_helper(child["name"], drop):
            _collect(child, transform, scene, out, drop)


def _scene_json(path: Path) -> dict:
    """The assimp JSON scene (``-fassjson``: node tree, meshes, materials) of a mesh file."""
    with tempfile.TemporaryDirectory(prefix="starmap_assimp_") as tmp:
        out = Path(tmp) / "scene.json"
        _run_assimp(["export", str(path), str(out), "-fassjson"], path)
        return json.loads(out.read_text())


def _pieces_mesh(pieces: list, colors: list) -> ObjMesh:
    """One ObjMesh from ``_collect``'s pieces, one material per distinct material index used."""
    offsets = np.cumsum([0] + [len(v) for v, _, _ in pieces])
    used = sorted({m for _, _, m in pieces})
    return ObjMesh(
        np.vstack([v for v, _, _ in pieces]),
        np.vstack([f + offsets[i] for i, (_, f, _) in enumerate(pieces)]),
        np.concatenate([np.full(len(f), used.index(m)) for _, f, m in pieces]).astype(np.int64),
        tuple((f"mat{m}", colors[m] if m < len(colors) else DEFAULT_COLOR) for m in used))


def scene_mesh(scene: dict, drop: tuple[str, ...] = ()) -> ObjMesh:
    """The whole node tree of an assimp JSON scene as one ObjMesh (scene frame), helper nodes
    (``_is_helper`` with ``drop``) and their children left out; ValueError when nothing is left."""
    root = scene["rootnode"]
    pieces: list = []
    if not _is_helper(root["name"], drop):
        _collect(root, np.eye(4), scene, pieces, drop)
    if not pieces:
        raise ValueError(f"no mesh left in scene {root['name']!r} after dropping helper nodes {drop}")
    return _pieces_mesh(pieces, _material_colors(scene))


def scene_objects(path) -> dict[str, ObjMesh]:
    """Top-level node name -> ObjMesh (scene frame, file units) of a scene file; nodes without meshes skipped."""
    scene = _scene_json(Path(path))
    colors = _material_colors(scene)
    objects: dict[str, ObjMesh] = {}
    for node in scene["rootnode"].get("children", []):
        pieces: list = []
        _collect(node, np.eye(4), scene, pieces)
        if pieces:
            objects[node["name"]] = _pieces_mesh(pieces, colors)
    return objects
