"""The one annotation schema shared by the synthetic generator and the real dataset readers.

A ``SampleRecord`` describes one object in one image. Units and frames:

- pixels are 0-based image pixels, x = column (right), y = row (down), pixel centres at integers;
- angles are radians (Pascal3D+ azimuth, elevation, in-plane theta; see ``starmap_ros.core.geometry``);
- ``keypoints_3d`` are in the object's canonical frame (z up, front toward -y, centred, largest side 1);
- ``keypoint_depth_px`` is each keypoint's view-frame z minus the object centre's, in image pixels at the
  object's distance (positive toward the camera); dividing by a crop side in pixels gives the depth channel.

Records serialise to one JSON object per line (``to_json`` / ``from_json``), which is the on-disk cache format.

Which camera the viewpoint is in (DESIGN.md "Perspective-correct crops"):

- perspective records (``extra["crop"] == "perspective"``, the synthetic generator's wide-camera option): the
  viewpoint, ``keypoint_depth_px`` and ``viewpoint.distance`` are those seen by the *virtual* camera turned by
  ``R_v = extra["virtual_rotation"]`` (3 x 3, real -> virtual optical frame) toward the box centre, which is
  what the network is asked to predict from the perspective crop
  (``starmap_ros.core.perspective.perspective_crop_for_box`` on ``box`` with ``camera_intrinsics()``).
  ``camera_rotation()`` gives the rotation in the real camera's view frame, D R_v^T D R.
- every other record (the default synthetic output, Pascal3D+, ObjectNet3D): the viewpoint is the one the
  affine crop is labelled with. For Pascal3D+ / ObjectNet3D that is the dataset's own convention: its camera
  looks at the object (the viewpoint's camera axis passes through the object centre) and the image is then
  shifted to the principal point (px, py), so the annotated rotation is already relative to the object's line
  of sight and the affine crop around the box is used as is; ``intrinsics`` is that shifted pinhole.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from starmap_ros.core.geometry import rotation_from_viewpoint
from starmap_ros.core.intrinsics import PinholeIntrinsics
from starmap_ros.core.perspective import real_view_rotation

SPLITS = ("train", "val", "test", "novel")
PERSPECTIVE_CROP = "perspective"  # extra["crop"] of records labelled in the virtual camera


@dataclass(frozen=True)
class Viewpoint:
    """Camera viewpoint of an object: angles in radians, distance in object units, focal/principal in px."""

    azimuth: float
    elevation: float
    theta: float
    distance: float = 0.0
    focal: float = 0.0
    principal_point: tuple[float, float] = (0.0, 0.0)

    def rotation(self) -> np.ndarray:
        """Rotation canonical -> view frame, (3, 3)."""
        return rotation_from_viewpoint(self.azimuth, self.elevation, self.theta)


@dataclass(frozen=True)
class SampleRecord:
    """One annotated object. Arrays are stored as nested lists so the record is hashable-free JSON data."""

    image_path: str
    image_size: tuple[int, int]  # (width, height)
    category: str
    instance: str
    box: tuple[float, float, float, float]  # x_min, y_min, x_max, y_max, image pixels
    viewpoint: Viewpoint
    intrinsics: tuple[tuple[float, float, float], ...]  # 3x3 camera matrix, pixels
    keypoint_names: tuple[str, ...]
    keypoints_2d: tuple[tuple[float, float], ...]  # (K, 2) image pixels
    visible: tuple[bool, ...]  # (K,)
    keypoints_3d: tuple[tuple[float, float, float], ...]  # (K, 3) canonical frame
    keypoint_depth_px: tuple[float, ...]  # (K,) see module docstring
    truncated: bool = False
    occluded: bool = False
    difficult: bool = False
    split: str = "train"
    source: str = "synthetic"
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        k = len(self.keypoint_names)
        lengths = {
            "keypoints_2d": len(self.keypoints_2d),
            "visible": len(self.visible),
            "keypoints_3d": len(self.keypoints_3d),
            "keypoint_depth_px": len(self.keypoint_depth_px),
        }
        bad = {name: n for name, n in lengths.items() if n != k}
        if bad:
            raise ValueError(f"record {self.image_path!r}: {k} keypoint names but lengths {bad}")
        if self.split not in SPLITS:
            raise ValueError(f"record {self.image_path!r}: split {self.split!r} not in {SPLITS}")

    @property
    def num_keypoints(self) -> int:
        return len(self.keypoint_names)

    def arrays(self) -> dict[str, np.ndarray]:
        """Keypoint fields as numpy arrays: xy (K, 2), visible (K,), canonical (K, 3), depth_px (K,)."""
        k = self.num_keypoints
        return {
            "xy": np.asarray(self.keypoints_2d, dtype=np.float64).reshape(k, 2),
            "visible": np.asarray(self.visible, dtype=bool).reshape(k),
            "canonical": np.asarray(self.keypoints_3d, dtype=np.float64).reshape(k, 3),
            "depth_px": np.asarray(self.keypoint_depth_px, dtype=np.float64).reshape(k),
        }

    def rotation(self) -> np.ndarray:
        """Ground-truth rotation canonical -> view frame, (3, 3) (the virtual camera's for perspective records)."""
        return self.viewpoint.rotation()

    @property
    def perspective_crop(self) -> bool:
        """True when the record is labelled in the virtual camera of a perspective crop (module docstring)."""
        return self.extra.get("crop") == PERSPECTIVE_CROP

    def virtual_rotation(self) -> np.ndarray | None:
        """R_v (3, 3, real -> virtual optical frame) of a perspective record, None otherwise."""
        if not self.perspective_crop:
            return None
        return np.asarray(self.extra["virtual_rotation"], dtype=np.float64).reshape(3, 3)

    def camera_rotation(self) -> np.ndarray:
        """Rotation canonical -> the real camera's view frame, (3, 3): D R_v^T D R for perspective records."""
        virtual = self.virtual_rotation()
        return self.rotation() if virtual is None else real_view_rotation(self.rotation(), virtual)

    def camera_intrinsics(self) -> PinholeIntrinsics:
        """The record's camera (``intrinsics`` K, ``extra["distortion"]`` / ``["distortion_model"]`` if any,
        ``image_size``); raises an ``IntrinsicsError`` for records without a calibrated camera (K = 0)."""
        return PinholeIntrinsics.from_matrix(self.intrinsics, self.extra.get("distortion", ()),
                                             self.extra.get("distortion_model", "none"), self.image_size)

    def to_json(self) -> str:
        return json.dumps(asdict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, line: str) -> SampleRecord:
        return cls.from_dict(json.loads(line))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SampleRecord:
        vp = dict(d["viewpoint"])
        vp["principal_point"] = tuple(vp.get("principal_point", (0.0, 0.0)))
        return cls(
            image_path=d["image_path"],
            image_size=tuple(d["image_size"]),
            category=d["category"],
            instance=d["instance"],
            box=tuple(float(v) for v in d["box"]),
            viewpoint=Viewpoint(**vp),
            intrinsics=tuple(tuple(float(v) for v in row) for row in d["intrinsics"]),
            keypoint_names=tuple(d["keypoint_names"]),
            keypoints_2d=tuple(tuple(float(v) for v in p) for p in d["keypoints_2d"]),
            visible=tuple(bool(v) for v in d["visible"]),
            keypoints_3d=tuple(tuple(float(v) for v in p) for p in d["keypoints_3d"]),
            keypoint_depth_px=tuple(float(v) for v in d["keypoint_depth_px"]),
            truncated=bool(d.get("truncated", False)),
            occluded=bool(d.get("occluded", False)),
            difficult=bool(d.get("difficult", False)),
            split=d.get("split", "train"),
            source=d.get("source", "synthetic"),
            extra=dict(d.get("extra", {})),
        )


def write_records(path: str, records: list[SampleRecord]) -> None:
    """Write records as JSON lines (one record per line)."""
    with open(path, "w", encoding="utf-8") as f:
        for record in records:
            f.write(record.to_json() + "\n")


def read_records(path: str) -> list[SampleRecord]:
    """Read a JSON-lines annotation file; a malformed line raises ValueError naming the file and line."""
    records = []
    with open(path, encoding="utf-8") as f:
        for number, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                records.append(SampleRecord.from_json(line))
            except (KeyError, TypeError, ValueError) as exc:
                raise ValueError(f"{path}:{number}: not a valid sample record ({exc})") from exc
    return records
