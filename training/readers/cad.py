"""CAD models of the Pascal3D+ / ObjectNet3D releases: meshes, 3-D keypoints and the canonical frame.

A category file (Pascal3D+ ``CAD/<cat>.mat``, ObjectNet3D ``CAD/mat/<cat>.mat``) holds a struct array named
after the category; each element is one CAD model with ``vertices`` (V, 3), ``faces`` (F, 3) with 1-based
vertex indices, and one field per keypoint name holding its 3-D location (3,) or ``[]`` where that model
lacks the keypoint. Some files also carry a ``pnames`` cell array listing the keypoint names; it is used for
the order when present.

Canonical frame (DESIGN.md): the release CAD frames already have z up and the camera at azimuth 0 on -y
(that is how ``project_3d.m`` defines azimuth), so the axes are kept as they are; only the origin and scale
change: ``canonical = (X - center) / size`` with ``center`` the centre of the model's vertex bounding box
and ``size`` its largest side, so the model spans [-0.5, 0.5] along its longest axis. The rotation from the
canonical frame to the view frame is therefore exactly the release viewpoint's.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .mat_utils import as_matrix, as_text, as_vector, field_names, get_field, load_mat, struct_list

# Fields of a CAD struct that are not keypoints.
_NON_KEYPOINT_FIELDS = frozenset({"vertices", "faces", "pnames", "name", "filename", "id"})


@dataclass(frozen=True)
class CadModel:
    """One CAD model: vertices (V, 3) and faces (F, 3, 0-based) in CAD units; keypoints name -> (3,) CAD units.

    ``keypoints`` holds only the keypoints this model has (empty fields are left out), in file order.
    """

    category: str
    index: int  # 1-based, as ``cad_index`` in the annotations
    vertices: np.ndarray
    faces: np.ndarray
    keypoints: dict[str, np.ndarray]

    @property
    def center(self) -> np.ndarray:
        """Centre of the vertex bounding box, (3,) CAD units."""
        return (self.vertices.min(axis=0) + self.vertices.max(axis=0)) / 2.0

    @property
    def size(self) -> float:
        """Largest side of the vertex bounding box, CAD units."""
        return float(np.max(self.vertices.max(axis=0) - self.vertices.min(axis=0)))

    def to_canonical(self, points) -> np.ndarray:
        """CAD points (N, 3) -> canonical frame (centred, largest side 1), (N, 3)."""
        return (np.asarray(points, dtype=np.float64).reshape(-1, 3) - self.center) / self.size


def _keypoint_order(struct, source: str | Path) -> list[str]:
    pnames = get_field(struct, "pnames")
    if pnames is not None:
        names = [as_text(n) for n in np.atleast_1d(pnames)]
        return [n for n in names if n]
    return [n for n in field_names(struct) if n not in _NON_KEYPOINT_FIELDS]


def _parse_model(struct, category: str, index: int, source: str | Path) -> CadModel:
    where = f"{source} [{category}({index})]"
    vertices = as_matrix(get_field(struct, "vertices"), 3, "vertices", where)
    faces_1based = as_matrix(get_field(struct, "faces"), 3, "faces", where).astype(np.int64)
    if faces_1based.size and (faces_1based.min() < 1 or faces_1based.max() > len(vertices)):
        raise ValueError(f"{where}: face indices must be 1-based vertex numbers in 1..{len(vertices)}, got "
                         f"{faces_1based.min()}..{faces_1based.max()}")
    keypoints = {}
    for name in _keypoint_order(struct, source):
        location = as_vector(get_field(struct, name), 3)
        if location is not None:
            keypoints[name] = location
    model = CadModel(category, index, vertices, faces_1based - 1, keypoints)
    if not model.size > 0:
        raise ValueError(f"{where}: the vertices span no volume; cannot normalise the model")
    return model


def load_cad_models(path: str | Path, category: str) -> list[CadModel]:
    """All CAD models of one category file, in file order (``models[cad_index - 1]``).

    The struct array is the variable named ``category``; a file with a single other non-private variable is
    accepted too. Raises ValueError naming the file when neither is found or a model is malformed.
    """
    data = load_mat(path)
    if category in data:
        value = data[category]
    else:
        public = [k for k in data if not k.startswith("__")]
        if len(public) != 1:
            raise ValueError(f"{path}: no variable named {category!r} (found {public}); expected the category's "
                             "CAD struct array")
        value = data[public[0]]
    structs = struct_list(value)
    if not structs:
        raise ValueError(f"{path}: variable {category!r} is not a struct array of CAD models")
    return [_parse_model(s, category, i + 1, path) for i, s in enumerate(structs)]


class CadLibrary:
    """Loads each category's CAD file once, on first use. ``path_for(category)`` gives the file."""

    def __init__(self, path_for) -> None:
        self._path_for = path_for
        self._models: dict[str, list[CadModel]] = {}

    def models(self, category: str) -> list[CadModel]:
        if category not in self._models:
            self._models[category] = load_cad_models(self._path_for(category), category)
        return self._models[category]

    def model(self, category: str, cad_index: int) -> CadModel:
        """The model for a 1-based ``cad_index``; raises ValueError when out of range."""
        models = self.models(category)
        if not 1 <= cad_index <= len(models):
            raise ValueError(f"cad_index {cad_index} out of range 1..{len(models)} for category {category!r}")
        return models[cad_index - 1]
