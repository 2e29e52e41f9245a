"""Scenes: objects posed in one camera, occluders, lights, backgrounds, and their exact annotations.

Frames (DESIGN.md): an object's pose is its rotation R (canonical -> view frame V) and the view-frame position
t of its canonical origin (the bounding-box centre). A sampled single-object view uses
R = rotation_from_viewpoint(azimuth, elevation, theta) and t = (dx, dy, -distance), with (dx, dy) a small
shift of the object's image position. Pixels: 0-based, u = column, v = row (see ``renderer``).

Visibility: a keypoint is visible when it projects inside the image and, at one of the 2 x 2 pixel centres
around its projection, the z-buffer is not nearer than the keypoint's optical depth minus a tolerance
(``VISIBILITY_TOLERANCE`` + the keypoint's slack + 1.5 pixel footprints). Otherwise it is hidden, by the
object itself or, if the nearest pixel shows another body, by that body (``occluded``). The same test on
the sample points of a symmetry-breaking feature (a bottle's label) gives the view's effective symmetry
(records' ``extra["symmetry"]`` and ``extra["view_symmetry"]``, ``starmap_ros.core.symmetry`` text form).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import cv2
import numpy as np

from starmap_ros.core.geometry import rotation_from_viewpoint, viewpoint_from_rotation
from training.records import SampleRecord, Viewpoint
from training.synthetic.categories import build_instance
from training.synthetic.instance import Instance, random_material
from training.synthetic.renderer import Camera, Frame, Light, Renderer, RenderItem, default_renderer
from training.synthetic.shapes import Mesh, box, cylinder, merge, sphere
from training.synthetic.textures import random_background, texture_pool
from training.synthetic.wide import WideCameraConfig, label_virtual_camera, sample_wide_view

# Canonical units (the object's largest side is 1). A keypoint counts as visible when the surface seen at its
# pixel is this close in depth: the point's neighbourhood is in view (a box corner seen past its own edge),
# while hiding by another part (a leg behind a leg, a wheel behind the body) is a larger gap.
VISIBILITY_TOLERANCE = 0.03
OCCLUDER_LABEL = 1000  # labels >= this mark occluders; objects are labelled 0, 1, ...


@dataclass(frozen=True)
class SceneObject:
    """An instance posed in the view frame: rotation (3, 3) canonical -> view, its centre's position (3,)."""

    instance: Instance
    rotation: np.ndarray
    translation: np.ndarray

    def to_view(self, points) -> np.ndarray:
        """Canonical (N, 3) points in the view frame."""
        rotated = np.asarray(points, dtype=np.float64) @ np.asarray(self.rotation).T
        return rotated + np.asarray(self.translation)


@dataclass(frozen=True)
class Occluder:
    """A mesh already placed in the view frame, drawn in front of objects; ``uv_points`` drive its texture."""

    mesh: Mesh
    material: object
    uv_points: np.ndarray


@dataclass(frozen=True)
class SampleConfig:
    """Random ranges of a single-object sample. Angles in degrees (converted where used), sizes as fractions.

    ``span``: the object's bounding-sphere diameter over the image size; ``offset``: the largest shift of the
    object's centre in the image, as a fraction of the image size; ``principal_jitter`` likewise. ``wide``:
    None (the default: a narrow camera, labelled for the affine crop) or a ``wide.WideCameraConfig`` (a wide
    camera, off-centre objects, labelled in the perspective crop's virtual camera; ``distance``, ``span`` and
    ``offset`` are then the wide config's).
    """

    size: int = 256
    elevation_deg: tuple[float, float] = (-10.0, 60.0)
    theta_deg: float = 20.0
    distance: tuple[float, float] = (1.8, 4.0)
    span: tuple[float, float] = (0.5, 0.95)
    offset: float = 0.1
    principal_jitter: float = 0.04
    occluder_prob: float = 0.5
    max_occluders: int = 2
    shadow_prob: float = 0.3
    blur_prob: float = 0.25
    noise_prob: float = 0.5
    min_visible_keypoints: int = 3
    max_tries: int = 8
    wide: WideCameraConfig | None = None

    def __post_init__(self) -> None:
        if self.size < 16:
            raise ValueError(f"image size must be >= 16 pixels, got {self.size}")
        if not (0 < self.distance[0] <= self.distance[1] and 0 < self.span[0] <= self.span[1]):
            raise ValueError(f"distance {self.distance} and span {self.span} must be positive (low, high)")


def sample_view(rng: np.random.Generator, config: SampleConfig, radius: float):
    """A random camera and object pose: returns (rotation (3, 3), translation (3,), Camera).

    ``radius``: the object's bounding-sphere radius (canonical units), used to set the focal length so the
    object's diameter spans ``config.span`` of the image at the sampled distance.
    """
    s = config.size
    azimuth = rng.uniform(0.0, 2 * np.pi)
    elevation = np.deg2rad(rng.uniform(*config.elevation_deg))
    theta = np.deg2rad(rng.uniform(-config.theta_deg, config.theta_deg))
    distance = rng.uniform(*config.distance)
    focal = rng.uniform(*config.span) * s / 2 * distance / max(radius, 1e-3)
    cx, cy = (s - 1) / 2 + rng.uniform(-1, 1, size=2) * config.principal_jitter * s
    du, dv = rng.uniform(-1, 1, size=2) * config.offset * s
    translation = np.array([du * distance / focal, -dv * distance / focal, -distance])
    camera = Camera(s, s, float(focal), float(cx), float(cy))
    return rotation_from_viewpoint(azimuth, elevation, theta), translation, camera


def sample_light(rng: np.random.Generator, shadow_prob: float = 0.3) -> Light:
    """A directional light from the camera's half-space (view frame), near-white, random shading weights."""
    direction = rng.normal(size=3)
    direction[2] = abs(direction[2]) + 0.3
    direction[1] = abs(direction[1]) if rng.random() < 0.7 else direction[1]  # mostly from above
    tint = 1.0 - rng.uniform(0.0, 0.25, size=3)
    direction = direction / np.linalg.norm(direction)
    return Light(tuple(float(v) for v in direction), tuple(float(v) for v in tint),
                 ambient=float(rng.uniform(0.35, 0.7)), diffuse=float(rng.uniform(0.3, 0.7)),
                 specular=float(rng.uniform(0.0, 0.3)), shadow=bool(rng.random() < shadow_prob))


def sample_occluders(rng: np.random.Generator, camera: Camera, obj: SceneObject,
                     count: int) -> list[Occluder]:
    """``count`` random boxes, bars and blobs between the camera and ``obj``, over its keypoints or body."""
    uv, _ = camera.project(obj.to_view(obj.instance.points))
    depth = -float(obj.translation[2])
    occluders = []
    for _ in range(count):
        target = uv[int(rng.integers(len(uv)))] + rng.normal(scale=0.05 * camera.width, size=2)
        z = depth * rng.uniform(0.35, 0.7)
        size = rng.uniform(0.12, 0.4) * z / depth  # world size that projects to 12-40 % of the object's size
        centre = np.array([(target[0] - camera.cx) * z / camera.focal,
                           -(target[1] - camera.cy) * z / camera.focal, -z])
        kind = rng.random()
        if kind < 0.4:
            dims = size * rng.uniform(0.3, 1.0, size=3)
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            local = box((0, 0, 0), dims, rotation=q * np.sign(np.linalg.det(q)))
        elif kind < 0.7:
            direction = rng.normal(size=3) * [1.0, 1.0, 0.2]
            direction *= size * rng.uniform(1.5, 4.0) / 2 / np.linalg.norm(direction)
            local = cylinder(-direction, direction, size * rng.uniform(0.08, 0.2), segments=10)
        else:
            local = sphere((0, 0, 0), size / 2 * rng.uniform(0.5, 1.0, size=3), segments=10)
        uv_points = local.vertices / max(float(np.ptp(local.vertices, axis=0).max()), 1e-6)
        material = random_material(rng, "any", 0.7)
        occluders.append(Occluder(local.transformed(1.0, centre), material, uv_points))
    return occluders


def _object_items(obj: SceneObject, label: int) -> list[RenderItem]:
    """One RenderItem per material of the object (parts sharing a material merge: fewer pybullet shapes)."""
    groups: dict = {}
    for part in obj.instance.parts:
        groups.setdefault(part.material, []).append(part.mesh)
    items = []
    for material, meshes in groups.items():
        canonical = merge(meshes)
        placed = Mesh(obj.to_view(canonical.vertices), canonical.faces)
        items.append(RenderItem(placed, material, label, uv_points=canonical.vertices))
    return items


def keypoint_visibility(uv: np.ndarray, z: np.ndarray, slack: np.ndarray, frame: Frame, label: int,
                        camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Visible (K,) and hidden-by-another-body (K,) flags of keypoints at pixels uv (K, 2), optical z (K,)."""
    h, w = frame.depth.shape
    inside = (uv[:, 0] >= -0.5) & (uv[:, 0] < w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] < h - 0.5)
    inside &= np.isfinite(uv).all(axis=1) & (z > camera.near)
    safe = np.where(np.isfinite(uv), uv, 0.0)
    c0 = np.clip(np.floor(safe[:, 0]).astype(int), 0, w - 1)
    r0 = np.clip(np.floor(safe[:, 1]).astype(int), 0, h - 1)
    c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
    seen = np.stack([frame.depth[r0, c0], frame.depth[r0, c1], frame.depth[r1, c0], frame.depth[r1, c1]])
    tolerance = VISIBILITY_TOLERANCE + slack + 1.5 * np.abs(z) / camera.focal
    visible = inside & np.any(seen >= z - tolerance, axis=0)
    nearest = frame.labels[np.clip(np.rint(safe[:, 1]).astype(int), 0, h - 1),
                           np.clip(np.rint(safe[:, 0]).astype(int), 0, w - 1)]
    hidden_by_other = inside & ~visible & (nearest >= 0) & (nearest != label)
    return visible, hidden_by_other


def view_symmetry(obj: SceneObject, label: int, frame: Frame, camera: Camera) -> str:
    """The symmetry of this view in text form: the instance's, or "none" while any sample point of a feature
    that breaks it (``Instance.features``) passes the keypoint visibility test in ``frame``."""
    inst = obj.instance
    seen = False
    for _name, points in inst.features:
        uv, z = camera.project(obj.to_view(points))
        visible, _ = keypoint_visibility(uv, z, np.zeros(len(points)), frame, label, camera)
        seen = seen or bool(visible.any())
    return inst.symmetry.effective(seen).to_text()


def object_record(obj: SceneObject, label: int, frame: Frame, camera: Camera,
                  num_occluders: int) -> SampleRecord:
    """The annotation of one rendered object (image_path empty, split "train": the caller sets both)."""
    inst = obj.instance
    uv, z = camera.project(obj.to_view(inst.points))
    visible, hidden_by_other = keypoint_visibility(uv, z, inst.slack, frame, label, camera)
    ys, xs = np.nonzero(frame.labels == label)
    vertex_uv, vertex_z = camera.project(obj.to_view(inst.vertices()))
    h, w = frame.depth.shape
    if len(xs):
        box_xyxy = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
    else:  # fully hidden: the projected extent clipped to the image
        lo = np.clip(vertex_uv.min(axis=0), 0, [w - 1, h - 1])
        hi = np.clip(vertex_uv.max(axis=0), 0, [w - 1, h - 1])
        box_xyxy = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    truncated = bool(np.any(vertex_z <= camera.near) or np.any(vertex_uv < -0.5)
                     or np.any(vertex_uv[:, 0] >= w - 0.5) or np.any(vertex_uv[:, 1] >= h - 0.5))
    centre_depth = -float(obj.translation[2])
    centre_uv, _ = camera.project(np.asarray(obj.translation)[None])
    rotated = inst.points @ np.asarray(obj.rotation).T
    azimuth, elevation, theta = viewpoint_from_rotation(obj.rotation)
    return SampleRecord(
        image_path="", image_size=(w, h), category=inst.category, instance=inst.instance_id, box=box_xyxy,
        viewpoint=Viewpoint(azimuth, elevation, theta, centre_depth, camera.focal, (camera.cx, camera.cy)),
        intrinsics=tuple(tuple(float(v) for v in row) for row in camera.intrinsics()),
        keypoint_names=inst.names,
        keypoints_2d=tuple((round(float(a), 4), round(float(b), 4)) for a, b in uv),
        visible=tuple(bool(v) for v in visible),
        keypoints_3d=tuple(tuple(round(float(c), 6) for c in p) for p in inst.points),
        keypoint_depth_px=tuple(round(float(d), 4) for d in rotated[:, 2] * camera.focal / centre_depth),
        truncated=truncated, occluded=bool(hidden_by_other.any()),
        extra={"translation": [round(float(v), 6) for v in obj.translation],
               "center_2d": [round(float(v), 4) for v in centre_uv[0]], "visible_pixels": int(len(xs)),
               "hidden_by_other": int(hidden_by_other.sum()), "num_occluders": num_occluders,
               "instance_seed": inst.seed, "symmetry": inst.symmetry.to_text(),
               "view_symmetry": view_symmetry(obj, label, frame, camera)},
    )


def _post_process(rng: np.random.Generator, image: np.ndarray, config: SampleConfig) -> np.ndarray:
    """Camera-like degradations: slight blur and sensor noise."""
    out = image
    if rng.random() < config.blur_prob:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(0.3, 0.9))
    if rng.random() < config.noise_prob:
        noise = rng.standard_normal(size=out.shape, dtype=np.float32) * np.float32(rng.uniform(1.0, 6.0))
        out = np.clip(out + noise + 0.5, 0, 255).astype(np.uint8)
    return out


def render_scene(objects: list[SceneObject], camera: Camera, background: np.ndarray | None = None,
                 occluders: list[Occluder] = (), light: Light | None = None,
                 renderer: Renderer | None = None) -> tuple[np.ndarray, list[SampleRecord], Frame]:
    """Render several posed objects (and occluders) with one camera; one record per object, in order.

    ``background`` (H, W, 3) uint8 fills the pixels no body covers (black when None). Returns the RGB image
    (H, W, 3) uint8, the records (image_path "" and split "train", to be set by the caller) and the Frame.
    """
    renderer = renderer or default_renderer(texture_pool)
    items = [item for label, obj in enumerate(objects) for item in _object_items(obj, label)]
    items += [RenderItem(o.mesh, o.material, OCCLUDER_LABEL + i, o.uv_points)
              for i, o in enumerate(occluders)]
    frame = renderer.render(items, camera, light or Light())
    image = frame.rgb
    if background is not None:
        if background.shape != image.shape:
            raise ValueError(f"background shape {background.shape} must match the image {image.shape}")
        image = np.where((frame.labels < 0)[:, :, None], background, image)
    records = [object_record(obj, label, frame, camera, len(occluders)) for label, obj in enumerate(objects)]
    return image, records, frame


def generate_sample(category: str, rng: np.random.Generator, size: int = 256,
                    config: SampleConfig | None = None, renderer: Renderer | None = None
                    ) -> tuple[np.ndarray, SampleRecord]:
    """One random single-object sample of ``category``: image (size, size, 3) uint8 RGB and its record.

    The record has image_path "" and split "train" (set them with ``dataclasses.replace``). Views with
    fewer than ``config.min_visible_keypoints`` visible keypoints are redrawn (up to ``config.max_tries``).
    """
    image, record, _ = generate_sample_frame(category, rng, size, config, renderer)
    return image, record


def generate_sample_frame(category: str, rng: np.random.Generator, size: int = 256,
                          config: SampleConfig | None = None, renderer: Renderer | None = None
                          ) -> tuple[np.ndarray, SampleRecord, Frame]:
    """``generate_sample`` and the rendered Frame (depth, labels; the object is label 0)."""
    return generate_instance_frame(lambda r: build_instance(category, int(r.integers(0, 2**31 - 1))), rng, size,
                                   config, renderer)


def generate_instance_frame(make_instance: Callable[[np.random.Generator], Instance], rng: np.random.Generator,
                            size: int = 256, config: SampleConfig | None = None, renderer: Renderer | None = None
                            ) -> tuple[np.ndarray, SampleRecord, Frame]:
    """``generate_sample_frame`` for any object: ``make_instance(rng)`` builds the instance of each try (a
    procedural build, or a real mesh restyled with random materials), then the view, occluders, background,
    light and degradations are drawn from ``rng`` as for procedural samples."""
    config = replace(config or SampleConfig(), size=size)
    for attempt in range(config.max_tries):
        instance = make_instance(rng)
        radius = float(np.linalg.norm(instance.vertices(), axis=1).max())
        if config.wide is None:
            rotation, translation, camera = sample_view(rng, config, radius)
        else:
            rotation, translation, camera = sample_wide_view(rng, config, radius)
        obj = SceneObject(instance, rotation, translation)
        count = int(rng.integers(1, config.max_occluders + 1)) if rng.random() < config.occluder_prob else 0
        occluders = sample_occluders(rng, camera, obj, count)
        background = random_background(rng, size, size)
        light = sample_light(rng, config.shadow_prob)
        image, (record,), frame = render_scene([obj], camera, background, occluders, light, renderer)
        if config.wide is not None:
            record = label_virtual_camera(record, rotation, translation, instance.points, camera)
        if sum(record.visible) >= config.min_visible_keypoints or attempt == config.max_tries - 1:
            return _post_process(rng, image, config), record, frame
    raise AssertionError("unreachable")
