"""One object annotation of the Pascal3D+ / ObjectNet3D releases -> a ``SampleRecord``.

Both releases store, per image, ``record.objects`` (a struct, or a struct array when there are several) with
``class``, ``bbox`` [x1 y1 x2 y2] (1-based MATLAB pixels), ``truncated``, ``occluded``, ``difficult``,
``cad_index`` (1-based), ``viewpoint`` and, in Pascal3D+, ``anchors`` (one field per keypoint name with
``location`` [x y] in 1-based pixels, or ``[]``, and ``status``; status 1 = visible and annotated).

Decisions on the awkward cases (all 0-based pixels after reading):

- viewpoint missing, empty, or with ``distance`` 0 or empty: the viewpoint is *unannotated*. The record keeps
  the coarse angles when present (else zeros), ``extra["viewpoint_annotated"] = False``, depth 0 and no
  intrinsics (zeros); it keeps only the keypoints annotated as visible (there is no projection to place the
  others). Users of the rotation or depth must skip such records (``StarMapDataset`` masks their depth).
- fine azimuth / elevation empty but distance set: the coarse angles are used (as the release toolbox does);
  theta, focal, viewport, px, py empty default to 0, 1, 2000 and the box centre (also the toolbox's rule).
- a keypoint the object's CAD model lacks (empty 3-D field) is dropped: a record keypoint always has its
  canonical 3-D location. One annotated as not visible gets its projected position and ``visible = False``.
- ``anchors`` absent or empty (no keypoint annotation for this object): with a viewpoint, every CAD keypoint
  is projected and its visibility is decided by ray casting against the object's CAD mesh and the image
  bounds (``extra["visibility"] = "mesh"``); without one the object has nothing to learn from and is skipped.
- depth: ``PascalCamera.relative_depth_px`` of each keypoint relative to the canonical centre (the CAD
  bounding-box centre), positive toward the camera.
- record viewpoint: angles in radians, ``distance`` in canonical units (CAD distance / the model's largest
  side; the raw CAD distance is ``extra["distance_cad"]``), ``focal`` = focal x viewport in pixels, principal
  point 0-based; ``intrinsics`` the matching pinhole matrix (optical frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from training.records import SampleRecord, Viewpoint

from .cad import CadModel
from .mat_utils import as_bool, as_float, as_int, as_text, as_vector, field_names, get_field, struct_list
from .projection import PascalCamera, mesh_visibility

VISIBLE_STATUS = 1
_NO_INTRINSICS = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class Anchor:
    """One 2-D keypoint annotation: location (2,) 0-based px or None, and the release's status code."""

    location: np.ndarray | None
    status: int

    @property
    def visible(self) -> bool:
        return self.status == VISIBLE_STATUS and self.location is not None


@dataclass(frozen=True)
class ObjectAnnotation:
    """A parsed release object. bbox 0-based px; camera None when the viewpoint is unannotated."""

    index: int  # 0-based position in record.objects
    category: str
    bbox: np.ndarray | None
    truncated: bool
    occluded: bool
    difficult: bool
    cad_index: int | None
    camera: PascalCamera | None
    coarse_angles_deg: tuple[float, float] = (0.0, 0.0)
    anchors: dict[str, Anchor] | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def parse_viewpoint(viewpoint, bbox: np.ndarray | None) -> tuple[PascalCamera | None, tuple[float, float]]:
    """(camera or None when unannotated, coarse (azimuth, elevation) in degrees) from a viewpoint struct."""
    coarse = (as_float(get_field(viewpoint, "azimuth_coarse"), 0.0),
              as_float(get_field(viewpoint, "elevation_coarse"), 0.0))
    distance = as_float(get_field(viewpoint, "distance"), 0.0)
    if distance is None or distance <= 0:
        return None, coarse
    azimuth = as_float(get_field(viewpoint, "azimuth"), coarse[0])
    elevation = as_float(get_field(viewpoint, "elevation"), coarse[1])
    focal = as_float(get_field(viewpoint, "focal"), 1.0)
    viewport = as_float(get_field(viewpoint, "viewport"), 2000.0)
    if not focal * viewport > 0:
        return None, coarse  # a degenerate camera is no annotation
    centre = (1.0, 1.0) if bbox is None else ((bbox[0] + bbox[2]) / 2 + 1.0, (bbox[1] + bbox[3]) / 2 + 1.0)
    camera = PascalCamera.from_release(
        azimuth, elevation, as_float(get_field(viewpoint, "theta"), 0.0), distance,
        focal, viewport, as_float(get_field(viewpoint, "px"), centre[0]),
        as_float(get_field(viewpoint, "py"), centre[1]))
    return camera, coarse


def parse_anchors(anchors) -> dict[str, Anchor] | None:
    """name -> Anchor (0-based location), or None when the object has no keypoint annotation at all."""
    structs = struct_list(anchors)
    if not structs:
        return None
    result = {}
    for name in field_names(structs[0]):
        entry = getattr(structs[0], name)
        location = as_vector(get_field(entry, "location"), 2)
        status = as_int(get_field(entry, "status"), 0)
        result[name] = Anchor(None if location is None else location - 1.0, status)
    return result or None


def parse_objects(record) -> list[ObjectAnnotation]:
    """All objects of a release ``record`` struct (a single object is not wrapped in an array there)."""
    objects = []
    for index, obj in enumerate(struct_list(get_field(record, "objects"))):
        bbox = as_vector(get_field(obj, "bbox"), 4)
        bbox = None if bbox is None else bbox - 1.0
        camera, coarse = parse_viewpoint(get_field(obj, "viewpoint"), bbox)
        objects.append(ObjectAnnotation(
            index=index, category=as_text(get_field(obj, "class")), bbox=bbox,
            truncated=as_bool(get_field(obj, "truncated")), occluded=as_bool(get_field(obj, "occluded")),
            difficult=as_bool(get_field(obj, "difficult")), cad_index=as_int(get_field(obj, "cad_index")),
            camera=camera, coarse_angles_deg=coarse, anchors=parse_anchors(get_field(obj, "anchors"))))
    return objects


def image_size_of(record, source) -> tuple[int, int]:
    """(width, height) from ``record.size`` (Pascal3D+) or ``record.imgsize`` (ObjectNet3D)."""
    size = get_field(record, "size")
    if size is not None:
        width, height = as_int(get_field(size, "width")), as_int(get_field(size, "height"))
        if width and height:
            return width, height
    imgsize = get_field(record, "imgsize")
    if imgsize is not None:
        values = np.asarray(imgsize, dtype=np.float64).ravel()
        if values.size >= 2:
            return int(values[0]), int(values[1])
    raise ValueError(f"{source}: record has neither size.width/height nor imgsize; cannot place the object")


def _keypoint_names(cad: CadModel, order: tuple[str, ...]) -> list[str]:
    known = [n for n in order if n in cad.keypoints]
    return known + [n for n in cad.keypoints if n not in order]


def _keypoints_2d(obj: ObjectAnnotation, cad: CadModel, names: list[str], image_size: tuple[int, int]
                  ) -> tuple[list[str], np.ndarray, np.ndarray, str]:
    """(kept names, xy (K, 2) 0-based px, visible (K,), visibility source) following the module rules."""
    cad_points = np.array([cad.keypoints[n] for n in names]).reshape(-1, 3)
    projected = obj.camera.project(cad_points)[0] if obj.camera is not None else None
    if obj.anchors is None:
        width, height = image_size
        inside = ((projected[:, 0] >= -0.5) & (projected[:, 0] <= width - 0.5)
                  & (projected[:, 1] >= -0.5) & (projected[:, 1] <= height - 0.5))
        seen = mesh_visibility(cad.vertices, cad.faces, cad_points, obj.camera.camera_center())
        return names, projected, inside & seen, "mesh"
    kept: list[tuple[str, np.ndarray, bool]] = []
    for i, name in enumerate(names):
        anchor = obj.anchors.get(name)
        if anchor is not None and anchor.visible:
            kept.append((name, anchor.location, True))
        elif projected is not None:
            kept.append((name, projected[i], False))
    xy = np.array([k[1] for k in kept], dtype=np.float64).reshape(-1, 2)
    return [k[0] for k in kept], xy, np.array([k[2] for k in kept], dtype=bool), "anchors"


def build_record(obj: ObjectAnnotation, cad: CadModel, order: tuple[str, ...], image_path: str,
                 image_size: tuple[int, int], split: str, source: str, extra: dict[str, Any]
                 ) -> SampleRecord | None:
    """The SampleRecord of one object, or None when it has no usable keypoint (see the module rules)."""
    if obj.anchors is None and obj.camera is None:
        return None
    names, xy, visible, visibility = _keypoints_2d(obj, cad, _keypoint_names(cad, order), image_size)
    if not names:
        return None
    cad_points = np.array([cad.keypoints[n] for n in names]).reshape(-1, 3)
    cam = obj.camera
    if cam is not None:
        depth = cam.relative_depth_px(cad_points, cad.center)
        viewpoint = Viewpoint(float(cam.azimuth), float(cam.elevation), float(cam.theta),
                              cam.distance / cad.size, cam.focal_px, tuple(float(p) for p in cam.principal))
        intrinsics = tuple(tuple(float(v) for v in row) for row in cam.intrinsics())
    else:
        depth = np.zeros(len(names))
        a, e = np.deg2rad(obj.coarse_angles_deg)
        viewpoint = Viewpoint(float(a), float(e), 0.0)
        intrinsics = _NO_INTRINSICS
    return SampleRecord(
        image_path=image_path, image_size=(int(image_size[0]), int(image_size[1])), category=cad.category,
        instance=f"{cad.category}_cad{cad.index:02d}", box=tuple(float(v) for v in obj.bbox),
        viewpoint=viewpoint, intrinsics=intrinsics, keypoint_names=tuple(names),
        keypoints_2d=tuple((float(x), float(y)) for x, y in xy), visible=tuple(bool(v) for v in visible),
        keypoints_3d=tuple(tuple(float(c) for c in p) for p in cad.to_canonical(cad_points)),
        keypoint_depth_px=tuple(float(d) for d in depth), truncated=obj.truncated, occluded=obj.occluded,
        difficult=obj.difficult, split=split, source=source,
        extra={**extra, "viewpoint_annotated": cam is not None, "visibility": visibility,
               "cad_index": cad.index, "object_index": obj.index,
               "distance_cad": None if cam is None else cam.distance})
