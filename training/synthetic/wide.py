"""Wide-angle cameras with off-centre objects, labelled in the virtual camera of the perspective crop.

The default generator centres each object (up to a small shift) in a narrow camera, where the affine crop is
a good approximation. This option draws a horizontal field of view in ``fov_deg`` (degrees), places the
object's centre anywhere up to ``offset`` of the way to the image edge, and labels the sample the way the
runtime will crop it (DESIGN.md "Perspective-correct crops", ``starmap_ros.core.perspective``):

- the pose is drawn relative to the object's own line of sight: the viewpoint (azimuth, elevation, theta)
  comes from the usual ranges in the virtual camera looking along the ray through the object's centre, and
  the real-camera rotation is ``D R_v0^T D R_seen`` (D = diag(1, -1, -1), view <-> optical frame);
- after rendering, the record is labelled in the virtual camera of the ray through the *box* centre (the crop
  the pipeline and the dataset will cut): ``viewpoint`` = the rotation that crop shows, ``D R_v D R_real``;
  ``keypoint_depth_px`` = the keypoints' virtual view-frame z relative to the centre x focal / distance;
  ``viewpoint.distance`` = the centre's distance along the virtual axis;
  ``extra`` gets ``crop: "perspective"``, ``virtual_rotation`` (R_v, 3 x 3, real -> virtual optical frame),
  ``camera_viewpoint`` (the real camera's azimuth, elevation, theta in radians) and ``horizontal_fov_deg``.

The object's size is set by ``span`` (its bounding-sphere diameter over the image width, as seen on the
axis), and the distance follows from it and the focal length.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from starmap_ros.core.geometry import rotation_from_viewpoint, viewpoint_from_rotation
from starmap_ros.core.perspective import (
    VIEW_FLIP,
    real_view_rotation,
    virtual_camera_rotation,
    virtual_view_rotation,
)
from training.records import PERSPECTIVE_CROP, SampleRecord, Viewpoint
from training.synthetic.renderer import Camera

if TYPE_CHECKING:
    from training.synthetic.scene import SampleConfig


@dataclass(frozen=True)
class WideCameraConfig:
    """Wide-camera sampling. fov_deg: (low, high) horizontal field of view in degrees; offset: the largest
    shift of the object's centre from the principal point, as a fraction of the room between the object's
    edge and the image edge (0 = centred, 1 = touching the edge); span: (low, high) bounding-sphere diameter
    over the image width."""

    fov_deg: tuple[float, float] = (40.0, 100.0)
    offset: float = 0.8
    span: tuple[float, float] = (0.2, 0.45)

    def __post_init__(self) -> None:
        low, high = self.fov_deg
        if not 1.0 <= low <= high < 170.0:
            raise ValueError(f"wide camera: fov_deg must be (low, high) with 1 <= low <= high < 170 degrees, "
                             f"got {self.fov_deg}")
        if not 0.0 <= self.offset <= 1.0:
            raise ValueError(f"wide camera: offset must be in [0, 1], got {self.offset}")
        if not 0.0 < self.span[0] <= self.span[1] <= 1.0:
            raise ValueError(f"wide camera: span must be (low, high) in (0, 1], got {self.span}")


def sample_wide_view(rng: np.random.Generator, config: SampleConfig, radius: float):
    """A wide camera and an off-centre object pose: (rotation (3, 3) canonical -> real view frame,
    translation (3,) of the centre in the real view frame, Camera). ``radius``: bounding-sphere radius."""
    wide = config.wide
    s = config.size
    fov = np.deg2rad(rng.uniform(*wide.fov_deg))
    focal = (s / 2.0) / np.tan(fov / 2.0)
    cx, cy = (s - 1) / 2 + rng.uniform(-1, 1, size=2) * config.principal_jitter * s
    span = rng.uniform(*wide.span)
    distance = max(radius, 1e-3) * focal / (span * s / 2.0)
    room = max(0.0, s / 2.0 - span * s / 2.0) * wide.offset
    u, v = np.array([cx, cy]) + rng.uniform(-1, 1, size=2) * room
    camera = Camera(s, s, float(focal), float(cx), float(cy))
    ray = np.linalg.solve(camera.intrinsics(), np.array([u, v, 1.0]))
    translation = VIEW_FLIP @ (distance * ray / np.linalg.norm(ray))
    seen = rotation_from_viewpoint(rng.uniform(0.0, 2 * np.pi), np.deg2rad(rng.uniform(*config.elevation_deg)),
                                   np.deg2rad(rng.uniform(-config.theta_deg, config.theta_deg)))
    rotation = real_view_rotation(seen, virtual_camera_rotation(camera.intrinsics(), (u, v)))
    return rotation, translation, camera


def label_virtual_camera(record: SampleRecord, rotation, translation, points, camera: Camera) -> SampleRecord:
    """The record relabelled in the virtual camera of its box centre (module docstring).

    rotation (3, 3) canonical -> real view frame and translation (3,) of the object as rendered; points
    (K, 3) its canonical keypoints; camera the renderer's (distortion-free) pinhole.
    """
    x0, y0, x1, y1 = record.box
    r_v = virtual_camera_rotation(camera.intrinsics(), ((x0 + x1) / 2.0, (y0 + y1) / 2.0))
    seen = virtual_view_rotation(rotation, r_v)
    distance = -float((VIEW_FLIP @ r_v @ VIEW_FLIP @ np.asarray(translation, dtype=np.float64))[2])
    depth = (np.asarray(points, dtype=np.float64) @ seen.T)[:, 2] * camera.focal / distance
    azimuth, elevation, theta = viewpoint_from_rotation(seen)
    real = record.viewpoint
    extra = {**record.extra, "crop": PERSPECTIVE_CROP, "virtual_rotation": r_v.tolist(),
             "camera_viewpoint": [real.azimuth, real.elevation, real.theta],
             "horizontal_fov_deg": round(float(np.rad2deg(2 * np.arctan(camera.width / 2 / camera.focal))), 4)}
    return replace(record, viewpoint=Viewpoint(azimuth, elevation, theta, distance, camera.focal,
                                               (camera.cx, camera.cy)),
                   keypoint_depth_px=tuple(round(float(d), 4) for d in depth), extra=extra)
