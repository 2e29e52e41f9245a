"""Pinhole camera, projection, and a z-buffer renderer (pybullet's TinyRenderer) with exact visibility.

Why TinyRenderer: it is a C++ software rasteriser that needs no display or GPU, runs in pybullet's DIRECT mode
and returns, for one call, the shaded RGB image, the z-buffer and a per-pixel body id. That is everything the
annotations need (visibility by depth test, the silhouette box, occlusion by which body is in front) at about
3 ms for a 256 x 256 frame of ~1000 triangles on one core here, with flat shading, a directional light,
optional shadows and textures. A numpy z-buffer would be several times slower in Python; OpenGL contexts
(EGL / moderngl) are not available on the CI machines.

Frames and units: everything is given in the view frame V (x right, y up, z toward the camera; pybullet's
world frame is V and its view matrix is the identity). A point p_v projects with the optical frame
p_o = diag(1, -1, -1) p_v as u = f x_o / z_o + cx, v = f y_o / z_o + cy (0-based pixel centres, u = column,
v = row). ``Frame.depth`` holds the optical z (distance along the optical axis) of the surface seen at each
pixel, ``inf`` on the background.

pybullet keeps some memory for every visual shape it has created, even after ``removeBody`` /
``resetSimulation`` (measured ~50-200 kB per shape); long runs should recycle their process every few
hundred frames, which ``training.synthetic.generate`` does.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass

import cv2
import numpy as np
import pybullet

from training.synthetic.shapes import Material, Mesh


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: image width and height in pixels, focal length and principal point in pixels."""

    width: int
    height: int
    focal: float
    cx: float
    cy: float
    near: float = 0.05
    far: float = 100.0

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2 or self.focal <= 0 or not 0 < self.near < self.far:
            raise ValueError(f"camera needs width, height >= 2, focal > 0 and 0 < near < far, got {self}")

    def intrinsics(self) -> np.ndarray:
        """The 3 x 3 camera matrix K (pixels)."""
        return np.array([[self.focal, 0.0, self.cx], [0.0, self.focal, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_view) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) view-frame points: pixels (N, 2) (u = column, v = row) and optical z (N,)."""
        p = np.asarray(points_view, dtype=np.float64).reshape(-1, 3)
        z = -p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.focal * p[:, 0] / z + self.cx
            v = -self.focal * p[:, 1] / z + self.cy
        return np.stack([u, v], axis=1), z

    def opengl_projection(self) -> list[float]:
        """Column-major OpenGL projection matrix reproducing ``project`` in the renderer's pixel grid.

        TinyRenderer samples pixel column c at window x = c and returns row r from window y = H - 1 - r
        (measured: with the OpenGL half-pixel convention its drawings sat +0.5 px right and 0.5 px up), so
        u = x_w and v = H - 1 - y_w here; ``test_synthetic_renderer`` checks projection against drawing.
        """
        w, h, f, n, far = self.width, self.height, self.focal, self.near, self.far
        m = np.zeros((4, 4))
        m[0, 0], m[0, 2] = 2 * f / w, 1 - 2 * self.cx / w
        m[1, 1], m[1, 2] = 2 * f / h, 2 * (self.cy + 1) / h - 1
        m[2, 2], m[2, 3], m[3, 2] = -(far + n) / (far - n), -2 * far * n / (far - n), -1.0
        return m.T.reshape(-1).tolist()

    def linear_depth(self, buffer: np.ndarray) -> np.ndarray:
        """Optical z from the renderer's [0, 1] depth buffer."""
        d = np.asarray(buffer, dtype=np.float64)
        return self.far * self.near / (self.far - (self.far - self.near) * d)


@dataclass(frozen=True)
class Light:
    """Directional light in the view frame (toward the light), colour RGB in [0, 1], shading coefficients."""

    direction: tuple[float, float, float] = (0.3, 0.6, 1.0)
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.5
    diffuse: float = 0.5
    specular: float = 0.1
    shadow: bool = False


@dataclass(frozen=True)
class RenderItem:
    """A mesh to draw, already placed in the view frame, with its material and an integer label >= 0.

    ``uv_points`` (V, 3) are the coordinates the texture is mapped from (usually the canonical vertices, so
    the texture moves with the object); defaults to the mesh vertices.
    """

    mesh: Mesh
    material: Material
    label: int
    uv_points: np.ndarray | None = None


@dataclass(frozen=True)
class Frame:
    """A rendered frame: rgb (H, W, 3) uint8, depth (H, W) optical z (inf = background), labels (H, W) int32
    (the ``RenderItem.label`` seen at each pixel, -1 = background)."""

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray


def flat_shaded_arrays(mesh: Mesh, uv_points: np.ndarray | None, texture_scale: float):
    """Vertices (V', 3), flat normals (V', 3), box-projected uvs (V', 2) in [0, 1] and triangle indices (3F,).

    Flat shading needs one normal per face, so a mesh vertex is split once per distinct face normal around
    it (coplanar triangles still share it: about half the vertices of a per-triangle soup, which matters
    because pybullet keeps memory per vertex). Each face takes its uv from the two coordinates of
    ``uv_points`` across its dominant normal axis, so a texture keeps its scale on every side of a part.
    """
    normals = mesh.face_normals()
    source = mesh.vertices if uv_points is None else np.asarray(uv_points, dtype=np.float64)
    base = normals if uv_points is None else Mesh(source, mesh.faces).face_normals()
    quantised = np.round(normals * 1000.0).astype(np.int64) + 1000  # each component in [0, 2000]
    normal_key = (quantised[:, 0] * 2001 + quantised[:, 1]) * 2001 + quantised[:, 2]
    corner_vertex = mesh.faces.reshape(-1)
    corner_key = corner_vertex * (2001**3) + np.repeat(normal_key, 3)
    _, first, indices = np.unique(corner_key, return_index=True, return_inverse=True)
    corner_face = first // 3
    axis = np.argmax(np.abs(base[corner_face]), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[axis]
    uv = np.take_along_axis(source[corner_vertex[first]], keep, axis=1)
    uv = np.clip((uv + 0.5) * texture_scale, 0.0, 1.0)
    return mesh.vertices[corner_vertex[first]], normals[corner_face], uv, indices.reshape(-1)


class Renderer:
    """One pybullet DIRECT client with a texture pool; ``render`` draws RenderItems with one camera and light.

    ``textures`` are (T, T, 3) uint8 RGB images; a material's ``texture`` indexes them (0 = untextured).
    Not thread-safe; use one per process (see ``default_renderer``).
    """

    def __init__(self, textures: list[np.ndarray]) -> None:
        self._client = pybullet.connect(pybullet.DIRECT)
        self._texture_ids: list[int] = []
        with tempfile.TemporaryDirectory(prefix="starmap_textures_") as tmp:
            for i, texture in enumerate(textures):
                path = os.path.join(tmp, f"texture_{i:03d}.png")
                cv2.imwrite(path, np.ascontiguousarray(texture[:, :, ::-1]))
                self._texture_ids.append(pybullet.loadTexture(path, physicsClientId=self._client))

    def close(self) -> None:
        if self._client >= 0:
            pybullet.disconnect(physicsClientId=self._client)
            self._client = -1

    def _add(self, item: RenderItem) -> int:
        vertices, normals, uvs, indices = flat_shaded_arrays(item.mesh, item.uv_points,
                                                             item.material.texture_scale)
        shape = pybullet.createVisualShape(
            pybullet.GEOM_MESH, vertices=vertices.tolist(), indices=indices.tolist(),
            normals=normals.tolist(), uvs=uvs.tolist(), rgbaColor=[*item.material.color, 1.0],
            physicsClientId=self._client)
        body = pybullet.createMultiBody(baseMass=0, baseVisualShapeIndex=shape, physicsClientId=self._client)
        texture = item.material.texture
        if 0 < texture < len(self._texture_ids):
            pybullet.changeVisualShape(body, -1, textureUniqueId=self._texture_ids[texture],
                                       physicsClientId=self._client)
        return body

    def render(self, items: list[RenderItem], camera: Camera, light: Light = Light()) -> Frame:
        """Draw ``items`` (view frame) with ``camera``; returns the Frame with labels of the items."""
        if self._client < 0:
            raise RuntimeError("renderer is closed")
        bodies = [self._add(item) for item in items]
        try:
            _, _, rgba, buffer, seg = pybullet.getCameraImage(
                camera.width, camera.height, viewMatrix=np.eye(4).reshape(-1).tolist(),
                projectionMatrix=camera.opengl_projection(), renderer=pybullet.ER_TINY_RENDERER,
                lightDirection=list(light.direction), lightColor=list(light.color),
                lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
                lightSpecularCoeff=light.specular, shadow=int(light.shadow), physicsClientId=self._client)
        finally:
            for body in bodies:
                pybullet.removeBody(body, physicsClientId=self._client)
        shape = (camera.height, camera.width)
        seg = np.asarray(seg, dtype=np.int64).reshape(shape)
        lookup = np.full(max(bodies, default=0) + 2, -1, dtype=np.int32)
        for body, item in zip(bodies, items):
            lookup[body] = item.label
        labels = np.where(seg >= 0, lookup[np.clip(seg, 0, len(lookup) - 1)], -1).astype(np.int32)
        depth = np.where(labels >= 0, camera.linear_depth(np.asarray(buffer).reshape(shape)), np.inf)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(*shape, 4)[:, :, :3].copy()
        return Frame(rgb, depth, labels)


_DEFAULT: dict[int, Renderer] = {}


def default_renderer(textures_factory) -> Renderer:
    """This process's shared Renderer, created on first use with ``textures_factory()`` (fork-safe by pid)."""
    pid = os.getpid()
    if pid not in _DEFAULT:
        _DEFAULT.clear()  # entries inherited from a parent process belong to the parent's client
        _DEFAULT[pid] = Renderer(textures_factory())
    return _DEFAULT[pid]
