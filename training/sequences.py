"""Rendered image sequences with exact ground truth for the temporal filter (issue 17, point 5).

Two kinds, both built from the demo bag's scene (``training.demo_bag``: procedural objects on a ground plane,
a pinhole camera looking at them, a procedural background, image noise):

- ``orbit``: still objects, the camera moves on an arc of ``arc_deg`` degrees around them (the demo bag);
- ``turn``: a still camera, one object turning about the world up axis by ``turn_deg`` degrees over the
  sequence (evenly, so the true change per frame is constant).

Each ``SequenceFrame`` holds the image, the detected boxes (silhouette boxes of objects at least
``demo_bag.MIN_BOX_PX`` large), their categories, the index of the scene object behind each box and the true
orientation of each in the camera's optical frame (x right, y down, z forward; canonical -> optical), so an
object's true change between frames is ``R_t R_{t-1}^T`` in that frame. Nothing here needs torch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from training.demo_bag import START_NS, DemoConfig, build_scene, camera_pose, render_frame

SEQUENCE_KINDS = ("orbit", "turn")


@dataclass(frozen=True)
class SequenceConfig:
    """kind: "orbit" or "turn"; frames at ``rate`` Hz of width x height px; objects in the scene (turn: the
    first one turns, by ``turn_deg`` degrees over the sequence); arc_deg: the camera's sweep (orbit only);
    noise: image noise sigma in grey levels; seed: scene, camera path and noise."""

    kind: str = "orbit"
    frames: int = 40
    rate: float = 10.0
    width: int = 320
    height: int = 240
    objects: int = 3
    arc_deg: float = 40.0
    turn_deg: float = 90.0
    noise: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in SEQUENCE_KINDS:
            raise ValueError(f"SequenceConfig: kind must be one of {SEQUENCE_KINDS}, got {self.kind!r}")
        if self.frames < 2 or not self.rate > 0:
            raise ValueError("SequenceConfig: need frames >= 2 and rate > 0 (Hz)")

    def demo_config(self) -> DemoConfig:
        """The demo bag's scene settings for this sequence (the turn has a still camera)."""
        arc = self.arc_deg if self.kind == "orbit" else 0.0
        objects = self.objects if self.kind == "orbit" else 1
        return DemoConfig(seconds=self.frames / self.rate, rate=self.rate, width=self.width, height=self.height,
                          objects=objects, arc_deg=arc, noise=self.noise, seed=self.seed)


@dataclass(frozen=True)
class SequenceFrame:
    """One frame: stamp (ns), RGB image (H, W, 3) uint8, boxes (N, 4) image px, categories (N,), object
    indices (N,) into the scene, true rotations (N, 3, 3) canonical -> optical frame, the camera's
    world -> view rotation (3, 3) (view frame: x right, y up, z toward the camera) and its pinhole K (3, 3) px."""

    stamp_ns: int
    image: np.ndarray
    boxes: np.ndarray
    categories: tuple[str, ...]
    object_indices: np.ndarray
    rotations_optical: np.ndarray
    camera_rotation: np.ndarray
    intrinsics: np.ndarray


def _turned(placed, kind: str, t: float, turn: float):
    """The scene objects at time fraction t in [0, 1]: the first one turned by t * turn (radians) about z."""
    if kind != "turn":
        return placed
    from starmap_ros.core.geometry import rot_z

    instance, rotation, position = placed[0]
    return [(instance, rot_z(t * turn) @ rotation, position), *placed[1:]]


def render_sequence(config: SequenceConfig) -> list[SequenceFrame]:
    """Render every frame of the sequence (pybullet, a few frames per second on a CPU core)."""
    from starmap_ros.core.geometry import view_to_optical
    from training.synthetic.renderer import Renderer
    from training.synthetic.textures import random_background, texture_pool

    demo = config.demo_config()
    placed, _ = build_scene(demo)
    rng = np.random.default_rng(demo.seed + 1)  # the demo bag's draw order: background, then camera centre
    background = random_background(rng, demo.height, demo.width)
    centre_azimuth = float(rng.uniform(-0.4, 0.4))
    noise_rng = np.random.default_rng(demo.seed + 2)
    period_ns = int(round(1e9 / config.rate))
    renderer = Renderer(texture_pool())
    frames = []
    try:
        for index in range(config.frames):
            rotation_wv, position = camera_pose(demo, index, centre_azimuth)
            scene = _turned(placed, config.kind, index / (config.frames - 1), math.radians(config.turn_deg))
            image, records, kept, camera, rotations = render_frame(demo, scene, rotation_wv, position, background,
                                                              renderer)
            noisy = image.astype(np.float32) + noise_rng.normal(0.0, demo.noise, image.shape)
            frames.append(SequenceFrame(
                START_NS + index * period_ns, np.clip(noisy + 0.5, 0, 255).astype(np.uint8),
                np.array([records[i].box for i in kept], dtype=np.float64).reshape(-1, 4),
                tuple(records[i].category for i in kept), np.array(kept, dtype=np.int64),
                np.array([view_to_optical(rotations[i]) for i in kept]).reshape(-1, 3, 3), rotation_wv,
                camera.intrinsics()))
    finally:
        renderer.close()
    return frames
