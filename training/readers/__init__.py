"""Readers for the official Pascal3D+ and ObjectNet3D releases, producing ``training.records.SampleRecord``s."""

from .cad import CadModel, load_cad_models
from .objectnet3d import read_objectnet3d
from .pascal3d import PASCAL3D_CATEGORIES, PASCAL3D_KEYPOINTS, read_pascal3d, starmap_split
from .projection import PascalCamera, mesh_visibility

__all__ = [
    "PASCAL3D_CATEGORIES",
    "PASCAL3D_KEYPOINTS",
    "CadModel",
    "PascalCamera",
    "load_cad_models",
    "mesh_visibility",
    "read_objectnet3d",
    "read_pascal3d",
    "starmap_split",
]
