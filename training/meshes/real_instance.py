"""A normalised real mesh as a ``training.synthetic.instance.Instance``: the scene renderer, the visibility test
and the record writer of the procedural generator then work on it unchanged.

One part per material (plain colour from the file, untextured: the generator's randomisation may replace it),
keypoints from ``keypoints.snap_keypoints`` with a small ``slack`` (canonical units) because a snapped point
lies exactly on a face and a z-buffer test on that face would otherwise flicker. The instance seed is the
CRC-32 of the model id, so a record names its mesh (``instance`` = "<category>-<seed>") reproducibly.
"""

from __future__ import annotations

import zlib

import numpy as np

from training.meshes.keypoints import snap_keypoints
from training.meshes.labels import ModelRow
from training.meshes.objfile import ObjMesh
from training.synthetic.instance import Instance
from training.synthetic.shapes import Material, Mesh, Part

KEYPOINT_SLACK = 0.01  # canonical units


def model_seed(model_id: str) -> int:
    """The instance seed of a real model: CRC-32 of its id (an int >= 0)."""
    return zlib.crc32(model_id.encode())


def material_parts(mesh: ObjMesh) -> tuple[Part, ...]:
    """One Part per used material, with only the vertices its faces use (pybullet keeps memory per vertex)."""
    parts = []
    for m, (name, color) in enumerate(mesh.materials):
        faces = mesh.faces[mesh.face_material == m]
        if not len(faces):
            continue
        used, local = np.unique(faces, return_inverse=True)
        parts.append(Part(name, Mesh(mesh.vertices[used], local.reshape(-1, 3)), Material(tuple(color))))
    return tuple(parts)


def real_instance(row: ModelRow, canonical: ObjMesh) -> Instance:
    """The Instance of a model row whose mesh is already in the canonical frame (``normalise.normalise_mesh``)."""
    names, points = snap_keypoints(row.category, canonical.vertices, canonical.faces)
    return Instance(row.category, model_seed(row.id), material_parts(canonical), names, points,
                    np.full(len(names), KEYPOINT_SLACK), row.symmetry, ())
