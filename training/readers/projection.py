"""The official Pascal3D+ / ObjectNet3D camera model, and keypoint visibility against a CAD mesh.

The release's ``project_3d.m`` places the camera at distance ``d`` from the CAD origin along the viewpoint,
``C = d (cos e sin a, -cos e cos a, sin e)`` (so azimuth 0 looks from -y), rotates the world by
``Rx(e - pi/2) Rz(-a)``, projects with focal length ``viewport * focal`` pixels along -z, turns the image by
the in-plane angle ``theta`` and flips y to image rows around the principal point ``(px, py)``. Turning the
2-D image by theta is the same as applying ``Rz(theta)`` to the camera coordinates before the perspective
division, so the whole rotation is ``starmap_ros.core.geometry.rotation_from_viewpoint(a, e, theta)`` =
``Rz(theta) Rx(e - pi/2) Rz(-a)`` (canonical -> view frame V: x right, y up, z toward the camera), and a CAD
point X lands in V at ``R X - (0, 0, d)``. The tests check this against a line-by-line transcription of the
MATLAB code.

Pixels: the release's ``px, py`` (and its bbox and anchors) are 1-based MATLAB pixels; ``PascalCamera``
holds 0-based ones (``from_release`` subtracts 1), so everything it returns is 0-based, x = column, y = row.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starmap_ros.core.geometry import rotation_from_viewpoint


@dataclass(frozen=True)
class PascalCamera:
    """A posed camera: angles in radians, distance in CAD units, focal in pixels, principal point 0-based px."""

    azimuth: float
    elevation: float
    theta: float
    distance: float
    focal_px: float
    principal: tuple[float, float]

    def __post_init__(self) -> None:
        if not (np.isfinite(self.distance) and self.distance > 0):
            raise ValueError(f"PascalCamera: distance must be positive, got {self.distance}")
        if not (np.isfinite(self.focal_px) and self.focal_px > 0):
            raise ValueError(f"PascalCamera: focal_px must be positive, got {self.focal_px}")

    @classmethod
    def from_release(cls, azimuth_deg: float, elevation_deg: float, theta_deg: float, distance: float,
                     focal: float, viewport: float, px_1based: float, py_1based: float) -> PascalCamera:
        """From the release's viewpoint fields (degrees, focal x viewport = pixels, 1-based principal point)."""
        return cls(np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg), np.deg2rad(theta_deg), float(distance),
                   float(focal) * float(viewport), (float(px_1based) - 1.0, float(py_1based) - 1.0))

    def rotation(self) -> np.ndarray:
        """Rotation (3, 3) CAD (canonical axes) -> view frame."""
        return rotation_from_viewpoint(self.azimuth, self.elevation, self.theta)

    def camera_center(self) -> np.ndarray:
        """The camera centre in CAD coordinates, (3,)."""
        a, e, d = self.azimuth, self.elevation, self.distance
        return np.array([d * np.cos(e) * np.sin(a), -d * np.cos(e) * np.cos(a), d * np.sin(e)])

    def to_view(self, points) -> np.ndarray:
        """CAD points (N, 3) -> view-frame points (N, 3), camera at the origin looking along -z."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return pts @ self.rotation().T - np.array([0.0, 0.0, self.distance])

    def project(self, points) -> tuple[np.ndarray, np.ndarray]:
        """CAD points (N, 3) -> (image pixels (N, 2) 0-based, forward depth (N,) in CAD units, > 0 in front)."""
        view = self.to_view(points)
        forward = -view[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.principal[0] + self.focal_px * view[:, 0] / forward
            v = self.principal[1] - self.focal_px * view[:, 1] / forward
        return np.stack([u, v], axis=1), forward

    def intrinsics(self) -> np.ndarray:
        """The pinhole matrix (3, 3) in 0-based pixels for the optical frame (REP 103: x right, y down)."""
        (cx, cy), f = self.principal, self.focal_px
        return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])

    def relative_depth_px(self, points, center) -> np.ndarray:
        """Each point's depth relative to ``center`` (3,), in image pixels at the centre's distance, (N,).

        ``(z_center - z_point) * focal_px / z_center`` with z the forward distance: positive toward the camera,
        the same scale as the image coordinates under weak perspective (DESIGN.md depth convention).
        """
        _, forward = self.project(points)
        _, center_forward = self.project(np.asarray(center, dtype=np.float64).reshape(1, 3))
        z_c = float(center_forward[0])
        if z_c <= 0:
            raise ValueError(f"relative_depth_px: the object centre is behind the camera (forward {z_c})")
        return (z_c - forward) * self.focal_px / z_c


def mesh_visibility(vertices, faces, points, camera_center, tolerance: float = 1e-4) -> np.ndarray:
    """True for each point (N, 3) that the camera sees: no mesh triangle crosses the segment to it.

    vertices (V, 3), faces (F, 3) 0-based vertex indices, all in CAD units; camera_center (3,). Möller-Trumbore
    ray/triangle tests, vectorised over points x triangles; hits within ``tolerance`` (a fraction of the
    segment) of the point itself are ignored, so a keypoint lying on the surface is not hidden by the
    triangles it lies on. Cost is N x F per object: fine for the release CAD models (hundreds to a few
    thousand faces).
    """
    verts = np.asarray(vertices, dtype=np.float64)
    tri = verts[np.asarray(faces, dtype=np.int64)]  # (F, 3, 3)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    origin = np.asarray(camera_center, dtype=np.float64).reshape(3)
    direction = pts - origin  # (N, 3); parameter t in (0, 1) is between camera and point
    edge1 = tri[:, 1] - tri[:, 0]
    edge2 = tri[:, 2] - tri[:, 0]
    pvec = np.cross(direction[:, None, :], edge2[None, :, :])  # (N, F, 3)
    det = np.einsum("fk,nfk->nf", edge1, pvec)
    valid = np.abs(det) > 1e-12
    inv_det = np.where(valid, 1.0 / np.where(valid, det, 1.0), 0.0)
    tvec = origin[None, :] - tri[:, 0]  # (F, 3)
    u = np.einsum("fk,nfk->nf", tvec, pvec) * inv_det
    qvec = np.cross(tvec, edge1)  # (F, 3)
    v = np.einsum("nk,fk->nf", direction, qvec) * inv_det
    t = np.einsum("fk,fk->f", edge2, qvec)[None, :] * inv_det
    eps = 1e-9
    hit = valid & (u >= -eps) & (v >= -eps) & (u + v <= 1 + eps) & (t > eps) & (t < 1.0 - tolerance)
    return ~np.any(hit, axis=1)
