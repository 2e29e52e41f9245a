"""Rendered image sequences with exact ground truth for the temporal filter (issue 17, point 5).

Two kinds, the demo bag's two motions (``training.demo_bag``: procedural objects on a ground plane, a pinhole
camera looking at them, a procedural background, image noise), rendered by its ``render_frames``, so a demo bag
written with the same settings (``--motion``, seed, size, frames) holds the same images and ground truth:

- ``orbit``: still objects, the camera moves on an arc of ``arc_deg`` degrees around them;
- ``turn``: a still camera, one object turning about the world up axis by ``turn_deg`` degrees over the
  sequence (evenly, so the true change per frame is constant).

Each ``SequenceFrame`` holds the image, the detected boxes (silhouette boxes of objects at least
``demo_bag.MIN_BOX_PX`` large), their categories, the index of the scene object behind each box and the true
orientation of each in the camera's optical frame (x right, y down, z forward; canonical -> optical), so an
object's true change between frames is ``R_t R_{t-1}^T`` in that frame. Nothing here needs torch.
"""

from __future__ import annotations

from contextlib import closing
from dataclasses import dataclass

import numpy as np

from training.demo_bag import MOTIONS, DemoConfig, build_scene, render_frames

SEQUENCE_KINDS = MOTIONS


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
        """The demo bag's settings for this sequence (the turn: one object, a still camera)."""
        objects = self.objects if self.kind == "orbit" else 1
        return DemoConfig(seconds=self.frames / self.rate, rate=self.rate, width=self.width, height=self.height,
                          objects=objects, arc_deg=self.arc_deg, noise=self.noise, seed=self.seed, motion=self.kind,
                          turn_deg=self.turn_deg)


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


def render_sequence(config: SequenceConfig) -> list[SequenceFrame]:
    """Render every frame of the sequence (pybullet, a few frames per second on a CPU core)."""
    from starmap_ros.core.geometry import view_to_optical

    demo = config.demo_config()
    placed, _ = build_scene(demo)
    frames = []
    with closing(render_frames(demo, placed)) as rendered:
        for f in rendered:
            frames.append(SequenceFrame(
                f.stamp_ns, f.image, np.array([f.records[i].box for i in f.kept], dtype=np.float64).reshape(-1, 4),
                tuple(f.records[i].category for i in f.kept), np.array(f.kept, dtype=np.int64),
                np.array([view_to_optical(f.rotations[i]) for i in f.kept]).reshape(-1, 3, 3), f.camera_rotation,
                f.camera.intrinsics()))
    return frames
