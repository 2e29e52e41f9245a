"""Contact sheets of normalised real meshes: each model at azimuth 0 / 90 / 180 with its keypoints and axes.

The check is by eye: at azimuth 0 the camera sits on -y looking at the object's front (DESIGN.md), so the first
tile of every row must show the front (a car's nose, a chair's seat edge, a monitor's screen), the second the
object's left side (+x: the object's own left), the third its back. Rendering uses the procedural generator's
scene renderer (``training.synthetic.scene.render_scene``) so the keypoint visibility drawn (filled = visible,
hollow = hidden) is the very test the training records use.
"""

from __future__ import annotations

import cv2
import numpy as np

from starmap_ros.core.geometry import rotation_from_viewpoint
from training.contact_sheet import draw_record
from training.synthetic.categories import get_category
from training.synthetic.instance import Instance
from training.synthetic.renderer import Camera, Light
from training.synthetic.scene import SceneObject, render_scene

AZIMUTHS_DEG = (0.0, 90.0, 180.0)
ELEVATION_DEG = 20.0
DISTANCE = 2.5  # canonical units (largest side 1)
BACKGROUND = 120  # mid grey: white and dark meshes both stand out


def view_camera(size: int) -> Camera:
    """A square camera at ``DISTANCE`` in which a canonical object's largest side (1) spans 80 % of the image."""
    focal = 0.8 * size * DISTANCE
    return Camera(size, size, focal, (size - 1) / 2.0, (size - 1) / 2.0)


def render_view(instance: Instance, azimuth_deg: float, size: int = 224, elevation_deg: float = ELEVATION_DEG):
    """RGB image (size, size, 3) uint8 and the SampleRecord of ``instance`` seen from (azimuth, elevation)."""
    rotation = rotation_from_viewpoint(np.radians(azimuth_deg), np.radians(elevation_deg), 0.0)
    obj = SceneObject(instance, rotation, np.array([0.0, 0.0, -DISTANCE]))
    background = np.full((size, size, 3), BACKGROUND, np.uint8)
    image, (record,), _ = render_scene([obj], view_camera(size), background, light=Light())
    return image, record


def model_tiles(model_id: str, split: str, instance: Instance, size: int = 224) -> list[np.ndarray]:
    """The BGR tiles of one model: one per azimuth, keypoints with their template ids, the id and azimuth."""
    names = get_category(instance.category).keypoint_names
    tiles = []
    for azimuth in AZIMUTHS_DEG:
        image, record = render_view(instance, azimuth, size)
        tile = draw_record(np.ascontiguousarray(image[:, :, ::-1]), record, names)
        caption = f"{model_id} [{split}] az {azimuth:.0f}"
        cv2.rectangle(tile, (0, size - 14), (size, size), (0, 0, 0), -1)
        cv2.putText(tile, caption, (3, size - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.32, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    return tiles


def contact_sheet(entries: list[tuple[str, str, Instance]], size: int = 224, per_row: int = 2) -> np.ndarray:
    """The BGR sheet of ``entries`` (model id, split, instance): ``per_row`` models of 3 views per row."""
    if not entries:
        raise ValueError("contact sheet needs at least one model")
    groups = [model_tiles(model_id, split, inst, size) for model_id, split, inst in entries]
    blank = [np.full((size, size, 3), 40, np.uint8)] * len(AZIMUTHS_DEG)
    while len(groups) % per_row:
        groups.append(blank)
    gap = np.full((size, 6, 3), 0, np.uint8)
    rows = [np.hstack([t for g in groups[i:i + per_row] for t in (*g, gap)][:-1])
            for i in range(0, len(groups), per_row)]
    return np.vstack(rows)
