"""Tiny Pascal3D+ / ObjectNet3D releases in the official layout, written with scipy.io.savemat, for tests.

Every CAD model is a box (8 corner keypoints, the rest at face centres). 2-D anchors are made with a
line-by-line transcription of the release's ``project_3d.m`` (``matlab_project_3d`` below: its own matrices,
1-based pixels), and visibility comes from the box's face orientations (a corner is seen when one of its
three faces looks at the camera), so the readers' own projection and ray casting are checked against
independent code. Awkward cases included: a single object (no struct array), an object of another class,
an unannotated viewpoint (distance 0), a missing viewpoint, empty anchors, a CAD model lacking a keypoint,
a keypoint "occluded by another object" (status 3 with a location), truncated / occluded / difficult VOC val
objects, an annotation file listed in no image set, a VOC image annotated under two categories.

``write_pascal3d_fixture(root)`` and ``write_objectnet3d_fixture(root)`` return the expected reading of each
object keyed by (annotation path relative to root, object index), 0-based pixels.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import scipy.io

from training.readers.pascal3d import PASCAL3D_KEYPOINTS

IMAGE_SIZE = (240, 180)  # width, height
FOCAL, VIEWPORT, DISTANCE = 1.0, 600.0, 20.0
FACE_KEYPOINTS = ((2, 1), (1, -1), (0, 1), (0, -1))  # (axis, sign): top, front (-y), +x side, -x side


def matlab_project_3d(x3d, azimuth_deg, elevation_deg, theta_deg, d, f, viewport, px, py):
    """Transcription of the release's project_3d.m: CAD points (N, 3) -> 1-based image pixels (N, 2)."""
    a, e, theta = np.deg2rad([azimuth_deg, elevation_deg, theta_deg])
    c = np.array([d * np.cos(e) * np.sin(a), -d * np.cos(e) * np.cos(a), d * np.sin(e)])
    a, e = -a, -(np.pi / 2 - e)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    r = rx @ rz
    p = np.diag([viewport * f, viewport * f, -1.0]) @ np.hstack([r, (-r @ c)[:, None]])
    x = p @ np.hstack([x3d, np.ones((len(x3d), 1))]).T
    x = x[:2] / x[2]
    r2d = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    x = (r2d @ x).T
    x[:, 1] = -x[:, 1]
    return x + np.array([px, py])


def matlab_forward_depth(x3d, azimuth_deg, elevation_deg, d):
    """Distance in front of the camera of CAD points (N,), from the same transcription (-z of R (X - C))."""
    a, e = np.deg2rad([azimuth_deg, elevation_deg])
    c = np.array([d * np.cos(e) * np.sin(a), -d * np.cos(e) * np.cos(a), d * np.sin(e)])
    a, e = -a, -(np.pi / 2 - e)
    rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return -((rx @ rz) @ (x3d - c).T)[2]


@dataclass
class BoxModel:
    """A box CAD model: sides (3,), centre offset (3,), keypoint names, names left empty in the file."""

    size: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    names: tuple[str, ...] = ()
    missing: tuple[str, ...] = ()

    def corners(self) -> np.ndarray:
        signs = np.array(list(itertools.product((-1, 1), repeat=3)), dtype=np.float64)
        return signs * np.asarray(self.size) / 2 + np.asarray(self.offset)

    def faces(self) -> np.ndarray:
        """(12, 3) triangles, 0-based; corner index = 4 * (x > 0) + 2 * (y > 0) + (z > 0)."""
        tris = []
        for axis, sign in itertools.product(range(3), (-1, 1)):
            i, j = [k for k in range(3) if k != axis]
            quad = []
            for si, sj in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                bits = [0, 0, 0]
                bits[axis], bits[i], bits[j] = sign > 0, si > 0, sj > 0
                quad.append(4 * bits[0] + 2 * bits[1] + bits[2])
            tris += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
        return np.array(tris)

    def keypoints(self) -> dict[str, np.ndarray]:
        points = list(self.corners())
        for axis, sign in FACE_KEYPOINTS:
            centre = np.asarray(self.offset, dtype=np.float64).copy()
            centre[axis] += sign * self.size[axis] / 2
            points.append(centre)
        return {name: points[i] for i, name in enumerate(self.names)}

    def visible(self, camera_center: np.ndarray) -> dict[str, bool]:
        """Analytic visibility of each keypoint from a camera outside the box."""
        half, off = np.asarray(self.size) / 2, np.asarray(self.offset)

        def faces_camera(axis: int, sign: int) -> bool:
            return sign * (camera_center[axis] - off[axis]) > half[axis]

        result = {}
        for i, name in enumerate(self.names):
            if i < 8:
                signs = np.array(list(itertools.product((-1, 1), repeat=3)))[i]
                result[name] = any(faces_camera(k, int(signs[k])) for k in range(3))
            else:
                result[name] = faces_camera(*FACE_KEYPOINTS[i - 8])
        return result

    def to_struct(self) -> dict:
        s = {"vertices": self.corners(), "faces": (self.faces() + 1).astype(np.float64)}
        for name, point in self.keypoints().items():
            s[name] = np.zeros((0, 0)) if name in self.missing else point
        return s


@dataclass
class FixtureObject:
    """One object to write. viewpoint = (azimuth, elevation, theta) degrees; px, py 1-based."""

    category: str
    cad_index: int
    viewpoint: tuple[float, float, float]
    px: float
    py: float
    viewpoint_mode: str = "full"  # "full", "distance0" (unannotated), "absent"
    anchors_mode: str = "full"  # "full", "empty", "status3" (first visible keypoint occluded by another)
    truncated: bool = False
    occluded: bool = False
    difficult: bool = False


@dataclass
class Expected:
    category: str
    split: str | None
    bbox: np.ndarray
    viewpoint_deg: tuple[float, float, float]
    viewpoint_annotated: bool
    names: list[str]
    xy: np.ndarray
    visible: np.ndarray
    depth_px: np.ndarray
    visibility: str
    canonical: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))


def _camera_center(az, el, d=DISTANCE):
    a, e = np.deg2rad([az, el])
    return np.array([d * np.cos(e) * np.sin(a), -d * np.cos(e) * np.cos(a), d * np.sin(e)])


def _struct_array(items: list[dict]):
    """A 1xN MATLAB struct array (every item has the same fields); one item is written as a bare struct."""
    if len(items) == 1:
        return items[0]
    arr = np.empty((1, len(items)), dtype=[(k, object) for k in items[0]])
    for i, item in enumerate(items):
        for k, v in item.items():
            arr[0, i][k] = v
    return arr


def _empty():
    return np.zeros((0, 0))


def _object_struct(obj: FixtureObject, model: BoxModel, names: tuple[str, ...]) -> tuple[dict, Expected]:
    az, el, th = obj.viewpoint
    kp = model.keypoints()
    pts = np.array([kp[n] for n in names])
    uv1 = matlab_project_3d(pts, az, el, th, DISTANCE, FOCAL, VIEWPORT, obj.px, obj.py)
    corners1 = matlab_project_3d(model.corners(), az, el, th, DISTANCE, FOCAL, VIEWPORT, obj.px, obj.py)
    bbox1 = np.concatenate([corners1.min(axis=0), corners1.max(axis=0)])
    seen = model.visible(_camera_center(az, el))
    anchors, status3_done = {}, False
    for i, name in enumerate(names):
        status, location = (1, uv1[i]) if seen[name] else (2, _empty())
        if obj.anchors_mode == "status3" and seen[name] and not status3_done:
            status, status3_done = 3, True
        if name in model.missing:
            status, location = 0, _empty()
        anchors[name] = {"location": location, "status": float(status)}
    annotated = obj.viewpoint_mode == "full"
    if obj.viewpoint_mode == "absent":
        viewpoint = _empty()
    else:
        viewpoint = {"azimuth_coarse": az, "elevation_coarse": el, "azimuth": az if annotated else _empty(),
                     "elevation": el if annotated else _empty(), "theta": th, "distance": DISTANCE if annotated
                     else 0.0, "focal": FOCAL, "px": obj.px, "py": obj.py, "viewport": VIEWPORT}
    struct = {"class": obj.category, "bbox": bbox1, "truncated": float(obj.truncated),
              "occluded": float(obj.occluded), "difficult": float(obj.difficult), "viewpoint": viewpoint,
              "anchors": _empty() if obj.anchors_mode == "empty" else anchors, "cad_index": float(obj.cad_index)}
    keep, vis = [], []
    for i, name in enumerate(names):
        if name in model.missing:
            continue
        if obj.anchors_mode == "empty":
            u, v = uv1[i] - 1
            inside = -0.5 <= u <= IMAGE_SIZE[0] - 0.5 and -0.5 <= v <= IMAGE_SIZE[1] - 0.5
            keep.append(i)
            vis.append(seen[name] and inside)
        elif annotated or anchors[name]["status"] == 1:
            keep.append(i)
            vis.append(anchors[name]["status"] == 1)
    centre = (model.corners().min(axis=0) + model.corners().max(axis=0)) / 2
    fwd = matlab_forward_depth(pts[keep], az, el, DISTANCE)
    fwd_c = matlab_forward_depth(centre[None], az, el, DISTANCE)[0]
    depth = (fwd_c - fwd) * VIEWPORT * FOCAL / fwd_c if annotated else np.zeros(len(keep))
    size = float(np.max(np.asarray(model.size)))
    expected = Expected(obj.category, None, bbox1 - 1, obj.viewpoint, annotated, [names[i] for i in keep],
                        uv1[keep] - 1, np.array(vis, dtype=bool), depth,
                        "mesh" if obj.anchors_mode == "empty" else "anchors", (pts[keep] - centre) / size)
    return struct, expected


def _draw_image(path: Path, drawn: list[tuple[FixtureObject, BoxModel]]) -> None:
    rng = np.random.default_rng(len(str(path)))
    image = np.full((IMAGE_SIZE[1], IMAGE_SIZE[0], 3), 90, dtype=np.uint8)
    image[:] += rng.integers(0, 40, size=image.shape, dtype=np.uint8)
    for obj, model in drawn:
        az, el, th = obj.viewpoint
        uv = matlab_project_3d(model.corners(), az, el, th, DISTANCE, FOCAL, VIEWPORT, obj.px, obj.py) - 1
        for k, tri in enumerate(model.faces()):
            colour = tuple(int(c) for c in (40 + 17 * k, 200 - 13 * k, 120 + 9 * (k % 5)))
            cv2.fillConvexPoly(image, np.rint(uv[tri]).astype(np.int32), colour)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), image)


PASCAL_MODELS = {
    "car": [BoxModel((1.0, 2.0, 0.8), names=PASCAL3D_KEYPOINTS["car"]),
            BoxModel((1.2, 1.6, 1.0), (0.0, 0.0, 0.5), PASCAL3D_KEYPOINTS["car"], ("left_back_trunk",))],
    "chair": [BoxModel((1.0, 1.1, 1.6), (0.0, 0.0, 0.8), PASCAL3D_KEYPOINTS["chair"]),
              BoxModel((0.9, 0.9, 1.8), names=PASCAL3D_KEYPOINTS["chair"])],
}


def _pascal_images() -> dict[tuple[str, str, str], list[FixtureObject]]:
    """(category folder, subset, image id) -> objects written in that annotation file."""
    car, chair = "car", "chair"
    shared_voc = [FixtureObject(car, 1, (60, 20, 0), 70, 90), FixtureObject(chair, 1, (300, 25, 5), 170, 90),
                  FixtureObject("person", 1, (0, 0, 0), 120, 40)]
    return {
        (car, "imagenet", "n02958343_0001"): [FixtureObject(car, 1, (30, 15, 5), 120, 90)],
        (car, "imagenet", "n02958343_0002"): [
            FixtureObject(car, 2, (200, 30, -10), 70, 90, anchors_mode="status3"),
            FixtureObject(car, 1, (120, 10, 0), 170, 90, anchors_mode="empty")],
        (car, "imagenet", "n02958343_0003"): [
            FixtureObject(car, 1, (300, 45, 15), 70, 90, viewpoint_mode="distance0"),
            FixtureObject(car, 2, (75, 20, 0), 170, 90, viewpoint_mode="absent")],
        (car, "imagenet", "n02958343_0099"): [FixtureObject(car, 1, (10, 10, 0), 120, 90)],
        (car, "pascal", "2008_000001"): shared_voc,
        (chair, "pascal", "2008_000001"): shared_voc,
        (car, "pascal", "2008_000002"): [FixtureObject(car, 1, (150, 12, 3), 70, 90),
                                         FixtureObject(car, 2, (250, 35, -5), 170, 90, truncated=True)],
        (car, "pascal", "2008_000003"): [FixtureObject(car, 1, (20, 5, 0), 70, 90, occluded=True),
                                         FixtureObject(car, 1, (100, 25, 0), 170, 90, difficult=True)],
        (chair, "imagenet", "n03001627_0001"): [FixtureObject(chair, 2, (45, 30, -8), 120, 90)],
        (chair, "pascal", "2008_000004"): [FixtureObject(chair, 2, (210, 20, 4), 120, 90)],
    }


_PASCAL_LISTS = {
    "Image_sets/car_imagenet_train.txt": "n02958343_0001\nn02958343_0002\n",
    "Image_sets/car_imagenet_val.txt": "n02958343_0003\n",
    "Image_sets/chair_imagenet_train.txt": "n03001627_0001\n",
    "Image_sets/chair_imagenet_val.txt": "",
    "PASCAL/VOCdevkit/VOC2012/ImageSets/Main/car_train.txt": "2008_000001  1\n2008_000004 -1\n",
    "PASCAL/VOCdevkit/VOC2012/ImageSets/Main/car_val.txt": "2008_000002  1\n2008_000003  1\n",
    "PASCAL/VOCdevkit/VOC2012/ImageSets/Main/chair_train.txt": "2008_000001  1\n",
    "PASCAL/VOCdevkit/VOC2012/ImageSets/Main/chair_val.txt": "2008_000002 -1\n2008_000004  1\n",
}
_SPLITS = {("imagenet", "n02958343_0001"): "train", ("imagenet", "n02958343_0002"): "train",
           ("imagenet", "n02958343_0003"): "train", ("imagenet", "n03001627_0001"): "train",
           ("pascal", "2008_000001"): "train", ("pascal", "2008_000002"): "test",
           ("pascal", "2008_000003"): "test", ("pascal", "2008_000004"): "test"}


def _write_cads(path: Path, category: str, models: list[BoxModel]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(str(path), {category: _struct_array([m.to_struct() for m in models])})


def write_pascal3d_fixture(root: str | Path) -> dict[tuple[str, int], Expected]:
    """Write the Pascal3D+ fixture under ``root``; returns expected readings of the objects that get records."""
    root = Path(root)
    for category, models in PASCAL_MODELS.items():
        _write_cads(root / "CAD" / f"{category}.mat", category, models)
    for rel, text in _PASCAL_LISTS.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(text)
    expected: dict[tuple[str, int], Expected] = {}
    for (category, subset, image_id), objects in _pascal_images().items():
        ext = ".JPEG" if subset == "imagenet" else ".jpg"
        structs, drawn = [], []
        for i, obj in enumerate(objects):
            models = PASCAL_MODELS.get(obj.category, PASCAL_MODELS["car"])
            names = PASCAL3D_KEYPOINTS.get(obj.category, PASCAL3D_KEYPOINTS["car"])
            struct, exp = _object_struct(obj, models[obj.cad_index - 1], names)
            if obj.category == "person":
                struct.update(viewpoint=_empty(), anchors=_empty(), cad_index=_empty())
            else:
                drawn.append((obj, models[obj.cad_index - 1]))
            structs.append(struct)
            hard = obj.truncated or obj.occluded or obj.difficult
            exp.split = _SPLITS.get((subset, image_id))
            keep = obj.category == category and exp.split is not None and not (exp.split == "test" and hard)
            if keep and exp.names:
                expected[(f"Annotations/{category}_{subset}/{image_id}.mat", i)] = exp
        record = {"filename": image_id + ext, "size": {"width": float(IMAGE_SIZE[0]),
                  "height": float(IMAGE_SIZE[1]), "depth": 3.0}, "objects": _struct_array(structs)}
        ann = root / "Annotations" / f"{category}_{subset}" / f"{image_id}.mat"
        ann.parent.mkdir(parents=True, exist_ok=True)
        scipy.io.savemat(str(ann), {"record": record})
        _draw_image(root / "Images" / f"{category}_{subset}" / (image_id + ext), drawn)
    return expected


OBJECTNET_MODELS = {
    "car": PASCAL_MODELS["car"],
    "kettle": [BoxModel((0.8, 1.0, 1.0), names=tuple(f"corner_{i}" for i in range(8)) + ("top_center",))],
}


def write_objectnet3d_fixture(root: str | Path) -> dict[tuple[str, int], Expected]:
    """Write the ObjectNet3D fixture (no anchors except one object; ``imgsize`` field); returns expectations."""
    root = Path(root)
    for category, models in OBJECTNET_MODELS.items():
        _write_cads(root / "CAD" / "mat" / f"{category}.mat", category, models)
    images = {"n00000001": ("train", [FixtureObject("kettle", 1, (40, 20, 0), 70, 90, anchors_mode="empty"),
                                       FixtureObject("car", 2, (130, 15, 5), 170, 90, anchors_mode="empty")]),
              "n00000002": ("val", [FixtureObject("car", 1, (250, 30, -5), 120, 90)])}
    (root / "Image_sets").mkdir(parents=True, exist_ok=True)
    (root / "Image_sets" / "train.txt").write_text("n00000001\n")
    (root / "Image_sets" / "val.txt").write_text("n00000002\n")
    (root / "Image_sets" / "test.txt").write_text("n00000003\n")  # withheld: no annotation file
    expected = {}
    for image_id, (split, objects) in images.items():
        structs, drawn = [], []
        for i, obj in enumerate(objects):
            model = OBJECTNET_MODELS[obj.category][obj.cad_index - 1]
            struct, exp = _object_struct(obj, model, model.names)
            if obj.anchors_mode == "empty":
                del struct["anchors"]
            structs.append(struct)
            drawn.append((obj, model))
            exp.split = split
            expected[(f"Annotations/{image_id}.mat", i)] = exp
        if any("anchors" not in s for s in structs):
            # A struct array needs the same fields in every element: drop the field from the whole file.
            for s in structs:
                s.pop("anchors", None)
        record = {"filename": image_id + ".JPEG", "imgsize": np.array([IMAGE_SIZE[0], IMAGE_SIZE[1], 3.0]),
                  "objects": _struct_array(structs)}
        ann = root / "Annotations" / f"{image_id}.mat"
        ann.parent.mkdir(parents=True, exist_ok=True)
        scipy.io.savemat(str(ann), {"record": record})
        _draw_image(root / "Images" / (image_id + ".JPEG"), drawn)
    return expected
