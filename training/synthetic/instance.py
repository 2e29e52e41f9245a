"""One procedural object instance: its parts, its named keypoints, and the canonical normalisation.

Canonical frame (DESIGN.md): z up, the object's front toward -y (the camera at azimuth 0 sits on -y), x the
left-right axis. Keypoint names use the object's own sides: ``left`` is +x (the object's own left, which
appears on the image's right at azimuth 0), ``right`` is -x, ``front`` is -y, ``back`` is +y, ``top`` is +z.
``normalise`` centres the bounding box of all part vertices at the origin and scales its largest side to 1,
moving mesh and keypoints together, so canonical coordinates lie in [-0.5, 0.5].

Each keypoint carries a ``slack`` (canonical units): how far inside its part's surface the point may sit from
the viewer's side, e.g. the radius of a leg whose bottom-cap centre is the keypoint. Visibility tests accept
that much extra depth, so a leg tip counts as visible whenever the leg's end is in view.

Each instance declares its symmetry about the canonical up axis (``starmap_ros.core.symmetry.Symmetry``,
geometry only: textures, which the network cannot use as an orientation cue, are ignored) and the canonical
sample points of the features that break it (``features``: name -> (M, 3)), so a scene can tell per view
whether the breaking feature (a bottle's label, a jug's handle) is in sight.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np

from starmap_ros.core.symmetry import NO_SYMMETRY, Symmetry
from training.synthetic.shapes import Material, Mesh, Part

TEXTURE_COUNT = 24  # size of the renderer's texture pool; index 0 is plain (untextured) white


@dataclass(frozen=True)
class Instance:
    """A built object: parts (meshes in canonical units), keypoint names (K,), points (K, 3), slack (K,).

    ``names`` follow the order of the category's full list; an instance has a subset of that list.
    ``seed`` is the instance's own seed, so ``build_instance(category, seed)`` rebuilds it exactly.
    ``symmetry`` about the canonical z axis; ``features``: (name, (M, 3) canonical points) of the features that
    break it (the names ``symmetry.broken_by`` lists, joined by "+").
    """

    category: str
    seed: int
    parts: tuple[Part, ...]
    names: tuple[str, ...]
    points: np.ndarray
    slack: np.ndarray
    symmetry: Symmetry = NO_SYMMETRY
    features: tuple[tuple[str, np.ndarray], ...] = ()

    @property
    def instance_id(self) -> str:
        return f"{self.category}-{self.seed}"

    def vertices(self) -> np.ndarray:
        """All part vertices stacked, (V, 3)."""
        return np.vstack([p.mesh.vertices for p in self.parts])


class InstanceBuilder:
    """Collects parts and keypoints in the builder's own units; ``build`` returns the normalised instance."""

    def __init__(self, category: str, names: tuple[str, ...], seed: int) -> None:
        self.category = category
        self.names = names
        self.seed = seed
        self._parts: list[Part] = []
        self._points: dict[str, tuple[np.ndarray, float]] = {}
        self._symmetry = NO_SYMMETRY
        self._features: dict[str, np.ndarray] = {}

    def symmetry(self, symmetry: Symmetry) -> None:
        """Declare the instance's symmetry about the canonical up axis (builder units are fine: z is up)."""
        self._symmetry = symmetry

    def feature(self, name: str, points) -> None:
        """Canonical sample points (M, 3) of a symmetry-breaking feature; repeated calls add points."""
        new = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self._features[name] = np.vstack([self._features[name], new]) if name in self._features else new

    def part(self, name: str, mesh: Mesh, material: Material) -> None:
        self._parts.append(Part(name, mesh, material))

    def keypoint(self, name: str, point, slack: float = 0.0) -> None:
        if name not in self.names:
            raise ValueError(f"{self.category}: keypoint {name!r} is not in the category's name list")
        if name in self._points:
            raise ValueError(f"{self.category}: keypoint {name!r} added twice")
        self._points[name] = (np.asarray(point, dtype=np.float64).reshape(3), float(slack))

    def build(self) -> Instance:
        if not self._parts or not self._points:
            raise ValueError(f"{self.category}: an instance needs parts and keypoints")
        names = tuple(n for n in self.names if n in self._points)
        points = np.array([self._points[n][0] for n in names])
        slack = np.array([self._points[n][1] for n in names])
        broken = tuple(n for n in self._symmetry.broken_by.split("+") if n)
        missing = [n for n in broken if n not in self._features]
        if missing:
            raise ValueError(f"{self.category}: symmetry broken by {missing} without feature points")
        features = tuple((n, self._features[n]) for n in broken)
        return normalise(Instance(self.category, self.seed, tuple(self._parts), names, points, slack,
                                  self._symmetry, features))


def normalise(instance: Instance) -> Instance:
    """Centre the instance's bounding box at the origin, scale its largest side to 1 (mesh and keypoints)."""
    vertices = instance.vertices()
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = float(np.max(hi - lo))
    if extent <= 0:
        raise ValueError(f"{instance.category}: instance has a degenerate bounding box")
    centre = (lo + hi) / 2.0
    scale = 1.0 / extent
    parts = tuple(Part(p.name, p.mesh.transformed(scale, -centre * scale), p.material)
                  for p in instance.parts)
    features = tuple((name, (points - centre) * scale) for name, points in instance.features)
    return Instance(instance.category, instance.seed, parts, instance.names,
                    (instance.points - centre) * scale, instance.slack * scale, instance.symmetry, features)


_COLOR_KINDS = {
    # (hue range, saturation range, value range); hue in [0, 1)
    "any": ((0.0, 1.0), (0.1, 0.9), (0.25, 0.95)),
    "wood": ((0.05, 0.12), (0.35, 0.75), (0.25, 0.75)),
    "fabric": ((0.0, 1.0), (0.15, 0.7), (0.3, 0.85)),
    "metal": ((0.0, 1.0), (0.0, 0.12), (0.35, 0.9)),
    "dark": ((0.0, 1.0), (0.0, 0.3), (0.05, 0.22)),
    "glass": ((0.5, 0.65), (0.1, 0.4), (0.15, 0.45)),
    "bright": ((0.0, 1.0), (0.5, 1.0), (0.6, 1.0)),
}


def random_color(rng: np.random.Generator, kind: str = "any") -> tuple[float, float, float]:
    """An RGB colour in [0, 1] from the HSV box of ``kind`` (any, wood, fabric, metal, dark, glass, ...)."""
    if kind not in _COLOR_KINDS:
        raise ValueError(f"colour kind {kind!r} not in {sorted(_COLOR_KINDS)}")
    (h0, h1), (s0, s1), (v0, v1) = _COLOR_KINDS[kind]
    rgb = colorsys.hsv_to_rgb(rng.uniform(h0, h1), rng.uniform(s0, s1), rng.uniform(v0, v1))
    return tuple(float(c) for c in rgb)


def random_material(rng: np.random.Generator, kind: str = "any", textured: float = 0.6) -> Material:
    """A material of colour ``kind``; with probability ``textured`` it takes a random pool texture."""
    texture = int(rng.integers(1, TEXTURE_COUNT)) if rng.random() < textured else 0
    return Material(random_color(rng, kind), texture, float(rng.uniform(0.5, 1.0)))
