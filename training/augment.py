"""Training augmentation: crop scale / shift / in-plane rotation, horizontal flip, colour jitter (numpy only).

Geometry: the augmented crop is still one crop of the same kind (a ``starmap_ros.core.crop.CropTransform``, one
``warpAffine``; or a ``starmap_ros.core.perspective.PerspectiveCropTransform``, one ``warpPerspective``), with its
centre shifted by ``shift * side`` image px, its side multiplied by ``scale`` and its ``rotation`` increased by
the sampled angle (radians; counter-clockwise as seen in the image). The crop module's contract gives the
ground-truth rotation after it: ``R_crop = Rz(rotation) @ R`` (view frame, z toward the camera; for a
perspective crop R is the virtual camera's for the shifted centre, which the dataset computes).

Horizontal flip is applied to the crop after warping (columns reversed), so a crop pixel x maps to
``size - 1 - x`` (pixel centres at integers). In the view frame that is ``F = diag(-1, 1, 1)``; writing
the flipped object as ``F R q = (F R F) (F q)`` shows what the network must see: the canview x negated
(``F q``, the canonical frame's x is the object's left-right axis) and the rotation ``F R F``, which for a
viewpoint (a, e, theta) is the viewpoint (-a, e, -theta). Depth is unchanged. Semantic names swap
left <-> right under a flip (``swap_left_right``): that only matters for the learned-id metric, since the
network sees canview coordinates, not names.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from starmap_ros.core.crop import CropMap
from starmap_ros.core.geometry import rot_z

FLIP_X = np.diag([-1.0, 1.0, 1.0])


@dataclass(frozen=True)
class AugmentConfig:
    """Augmentation ranges. Scale and shift are fractions of the crop side; rotation in degrees."""

    scale_jitter: float = 0.25  # side * clip(1 + N(0, s), 1 - s, 1 + s)
    shift_jitter: float = 0.1  # centre += U(-j, j) * side per axis
    rotation_deg: float = 30.0  # angle = clip(N(0, r), -2r, 2r) when rotating
    rotation_prob: float = 0.4
    flip_prob: float = 0.5
    color_jitter: float = 0.2  # per-channel gain U(1 - c, 1 + c)
    brightness_jitter: float = 0.1  # additive offset U(-b, b) on a 0-1 scale
    contrast_jitter: float = 0.2  # (x - mean) * U(1 - c, 1 + c) + mean

    def __post_init__(self) -> None:
        for name in ("scale_jitter", "shift_jitter", "rotation_deg", "color_jitter", "brightness_jitter",
                     "contrast_jitter"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"AugmentConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.scale_jitter >= 1 or self.color_jitter >= 1 or self.contrast_jitter >= 1:
            raise ValueError("AugmentConfig: scale_jitter, color_jitter and contrast_jitter must be < 1")
        for name in ("rotation_prob", "flip_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"AugmentConfig.{name} must be a probability in [0, 1], got {getattr(self, name)}")


@dataclass(frozen=True)
class Augmentation:
    """One sampled augmentation. rotation in radians; shift (dx, dy) in crop sides; gains per RGB channel."""

    scale: float = 1.0
    shift: tuple[float, float] = (0.0, 0.0)
    rotation: float = 0.0
    flip: bool = False
    gains: tuple[float, float, float] = (1.0, 1.0, 1.0)
    brightness: float = 0.0
    contrast: float = 1.0


IDENTITY = Augmentation()


def sample_augmentation(config: AugmentConfig, rng: np.random.Generator) -> Augmentation:
    """Draw one augmentation; the draw order is fixed, so a seeded generator reproduces it."""
    s = config.scale_jitter
    scale = float(np.clip(1.0 + rng.normal() * s, 1.0 - s, 1.0 + s))
    shift = tuple(float(v) for v in rng.uniform(-config.shift_jitter, config.shift_jitter, size=2))
    r = np.deg2rad(config.rotation_deg)
    angle = float(np.clip(rng.normal() * r, -2 * r, 2 * r))
    rotation = angle if rng.uniform() < config.rotation_prob else 0.0
    flip = bool(rng.uniform() < config.flip_prob)
    gains = tuple(float(v) for v in rng.uniform(1 - config.color_jitter, 1 + config.color_jitter, size=3))
    brightness = float(rng.uniform(-config.brightness_jitter, config.brightness_jitter))
    contrast = float(rng.uniform(1 - config.contrast_jitter, 1 + config.contrast_jitter))
    return Augmentation(scale, shift, rotation, flip, gains, brightness, contrast)


def augment_transform(transform: CropMap, aug: Augmentation) -> CropMap:
    """The crop (of the same kind) after scale, shift and rotation (image px; the flip is applied to the warped
    crop)."""
    cx, cy = transform.center
    return replace(transform, center=(cx + aug.shift[0] * transform.side, cy + aug.shift[1] * transform.side),
                   side=transform.side * aug.scale, rotation=transform.rotation + aug.rotation)


def augment_rotation(rotation: np.ndarray, aug: Augmentation) -> np.ndarray:
    """Ground-truth view-frame rotation (3, 3) after the augmentation: Rz(angle) R, then F . F if flipped."""
    r = rot_z(aug.rotation) @ np.asarray(rotation, dtype=np.float64)
    return flip_rotation(r) if aug.flip else r


def flip_rotation(rotation: np.ndarray) -> np.ndarray:
    """The rotation of the mirrored object with negated canview x: F R F, F = diag(-1, 1, 1)."""
    return FLIP_X @ np.asarray(rotation, dtype=np.float64) @ FLIP_X


def flip_viewpoint(azimuth: float, elevation: float, theta: float) -> tuple[float, float, float]:
    """The viewpoint (radians) of the horizontally flipped image: (-a, e, -theta)."""
    return -azimuth, elevation, -theta


def flip_crop_points(points, size: int) -> np.ndarray:
    """Crop pixels (N, 2) mirrored left-right in a crop of ``size`` px: x -> size - 1 - x."""
    pts = np.array(points, dtype=np.float64).reshape(-1, 2)
    pts[:, 0] = size - 1 - pts[:, 0]
    return pts


def flip_canonical(points) -> np.ndarray:
    """Canonical points (N, 3) of the mirrored object: x negated."""
    pts = np.array(points, dtype=np.float64).reshape(-1, 3)
    pts[:, 0] = -pts[:, 0]
    return pts


def apply_color(crop: np.ndarray, aug: Augmentation) -> np.ndarray:
    """Colour jitter of a uint8 RGB crop (S, S, 3): per-channel gain, contrast about the mean, brightness."""
    if aug.gains == (1.0, 1.0, 1.0) and aug.brightness == 0.0 and aug.contrast == 1.0:
        return crop
    x = crop.astype(np.float32) * (np.asarray(aug.gains, dtype=np.float32) / 255.0)
    mean = float(x.mean())
    x = (x - mean) * aug.contrast + mean + aug.brightness
    return np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)


def swap_left_right(name: str) -> str:
    """A keypoint name with its ``left`` / ``right`` tokens exchanged ('leg_front_left' -> 'leg_front_right').

    Tokens are the ``_``-separated parts; names without such a token are returned unchanged.
    """
    swap = {"left": "right", "right": "left"}
    return "_".join(swap.get(token, token) for token in name.split("_"))


def left_right_permutation(names) -> np.ndarray:
    """Index array p (K,) with names[p[i]] == swap_left_right(names[i]) (i itself when no partner exists)."""
    index = {name: i for i, name in enumerate(names)}
    return np.array([index.get(swap_left_right(name), i) for i, name in enumerate(names)], dtype=np.int64)
