"""Procedural railway vehicle: a locomotive or railcar with a shaped cab nose, bogies and roof gear.

Same conventions as ``vehicles``: builder units are metres, the rail top at z = 0, the cab nose toward -y, the
vehicle's own left at +x; ``InstanceBuilder.build`` normalises, so the length (3.5 - 5.8 times the width) becomes
the largest side. Keypoints follow the Pascal3D+ train loosely: the nose tip, the windscreen corners, the
front and back bottom corners, the back end's top corners, the back end's tip, the outermost wheels (axle box
caps) and the pantograph's head.

Styles: a "streamliner" railcar (long sloped nose, flat back with gangway and coupler), a "locomotive" (short
steep nose, flat back, two- or three-axle bogies) and a "double" ended railcar with the same nose at both ends.
Single-cab vehicles have no symmetry about the up axis (the default ``NO_SYMMETRY``). A double-ended one is
built point-symmetric about its centre (both noses, bogies, windows, doors and roof gear map onto each other
under a half turn, its pantograph a symmetric diamond at the centre), so it declares ``Symmetry.discrete(2)``;
its back keypoints are the back cab's counterparts of the front ones (tail tip, windscreen top, bottom
corners). Keypoint counts vary with the pantograph (electric) or roof boxes (diesel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from starmap_ros.core.symmetry import Symmetry
from training.synthetic.furniture import SIDES
from training.synthetic.instance import Instance, InstanceBuilder, random_material
from training.synthetic.shapes import Material, box, box_corner, convex_hull, cylinder

TRAIN_KEYPOINTS = (
    "nose_tip", "windscreen_top_left", "windscreen_top_right", "windscreen_bottom_left", "windscreen_bottom_right",
    "front_bottom_left", "front_bottom_right", "back_top_left", "back_top_right", "back_bottom_left",
    "back_bottom_right", "tail_tip", "wheel_front_left", "wheel_front_right", "wheel_back_left",
    "wheel_back_right", "pantograph_top",
)

GAUGE_HALF = 0.72  # m, half the standard gauge (1435 mm): the wheels' inner faces sit just inside
HUB_X = 0.87  # m, |x| of the axle box caps: the wheel keypoints
LAMP_WHITE = Material((0.95, 0.93, 0.85))  # lamps and insulators


@dataclass(frozen=True)
class _Section:
    """The body's cross-section (m): half width, body bottom z, side top z, roof top z and the half width of
    the roof's flat top."""

    half: float
    z_b: float
    z_top: float
    z_roof: float
    roof_half: float

    def points(self, y: float) -> list[tuple[float, float, float]]:
        """The section's six outline points at ``y``: bottom and side-top corners, the roof top's edges."""
        pts = [(sx * self.half, y, z) for sx in (1, -1) for z in (self.z_b, self.z_top)]
        return pts + [(sx * self.roof_half, y, self.z_roof) for sx in (1, -1)]


@dataclass(frozen=True)
class _Nose:
    """A cab nose's shape (m): length, half width and top z of its tip face, the windscreen's span as
    fractions (t0, t1) of the slope from the tip face's top edge to the roof, and the plan bulge in [0, 1)."""

    length: float
    tip_half: float
    z_face: float
    t0: float
    t1: float
    bulge: float


def _nose_shape(rng, style: str, sec: _Section, length: float) -> _Nose:
    """Random nose proportions for ``style``: long and low for railcars (less long when double-ended), short
    and steep for locomotives."""
    height = sec.z_top - sec.z_b
    if style == "locomotive":
        return _Nose(2 * sec.half * rng.uniform(0.25, 0.45), sec.half * rng.uniform(0.85, 0.98),
                     sec.z_b + height * rng.uniform(0.5, 0.7), rng.uniform(0.1, 0.25), rng.uniform(0.75, 0.9),
                     rng.uniform(0.0, 0.3))
    longest = rng.uniform(0.6, 1.3) if style == "double" else rng.uniform(0.6, 2.0)  # two noses share the length
    return _Nose(min(2 * sec.half * longest, length * 0.28), sec.half * rng.uniform(0.5, 0.75),
                 sec.z_b + height * rng.uniform(0.25, 0.45), rng.uniform(0.3, 0.45), rng.uniform(0.8, 0.93),
                 rng.uniform(0.45, 0.8))


def _nose(b: InstanceBuilder, sec: _Section, shape: _Nose, y_end: float, sy: int, paint: Material,
          glass: Material, lamp: Material) -> dict[str, np.ndarray]:
    """A cab nose (m) from the body's end section to its tip face at ``y_end`` (sy = -1: front, +1: back),
    a windscreen slab on its sloped top and two lamps in its tip face. Returns its keypoint candidates:
    "tip" (the tip face's centre), "top_<side>" / "low_<side>" (the windscreen's outer upper / lower
    corners) and "bottom_<side>" (the tip face's bottom corners)."""
    y_j = y_end - sy * shape.length
    pts = sec.points(y_j) + [(sx * shape.tip_half, y_end, z) for sx in (1, -1) for z in (sec.z_b, shape.z_face)]

    def slope(t: float) -> tuple[float, float]:  # (y, z) on the plane through the tip's top edge and the roof
        return y_end + t * (y_j - y_end), shape.z_face + t * (sec.z_roof - shape.z_face)

    if shape.bulge > 0:  # rounded plan: a wider section part way back, its top on the same plane
        y_m, z_m = slope(0.35)
        half_m = shape.tip_half + (sec.half - shape.tip_half) * max(shape.bulge, 0.36)
        pts += [(sx * half_m, y_m, z) for sx in (1, -1) for z in (sec.z_b, z_m)]
    b.part("nose", convex_hull(pts), paint)
    normal = np.array([0.0, sy * (sec.z_roof - shape.z_face), shape.length])
    normal *= 0.012 / np.linalg.norm(normal)  # half the windscreen's thickness, out of the slope
    hw = 0.85 * min(shape.tip_half, sec.roof_half)
    corners = {f"{tb}_{side}": np.array([sx * hw, *slope(t)]) for tb, t in (("top", shape.t1), ("low", shape.t0))
               for side, sx in SIDES}
    b.part("windscreen", convex_hull([c + s * normal for c in corners.values() for s in (1, -1)]), glass)
    keypoints = {name: c + normal for name, c in corners.items()}
    z_lamp = sec.z_b + (shape.z_face - sec.z_b) * 0.45
    r = min(0.14, (shape.z_face - sec.z_b) * 0.18)
    for side, sx in SIDES:
        lamp_at = (sx * shape.tip_half * 0.6, y_end, z_lamp)
        b.part("lamp", cylinder(lamp_at - np.array([0, sy * 0.05, 0]), lamp_at + np.array([0, sy * 0.004, 0]), r,
                                segments=12), lamp)
        keypoints[f"bottom_{side}"] = np.array([sx * shape.tip_half, y_end, sec.z_b])
    keypoints["tip"] = np.array([0.0, y_end, (sec.z_b + shape.z_face) / 2])
    return keypoints


def _bogie(b: InstanceBuilder, y_c: float, axles: int, spacing: float, r_w: float, z_b: float,
           metal: Material, dark: Material) -> np.ndarray:
    """A bogie (m) centred at ``y_c``: ``axles`` wheelsets ``spacing`` apart on the standard gauge with axle
    box caps at |x| = HUB_X, two side frames above the caps and a bolster up to the body; returns the axle ys."""
    ys = y_c + spacing * (np.arange(axles) - (axles - 1) / 2)
    for y in ys:
        b.part("axle", cylinder((-GAUGE_HALF, y, r_w), (GAUGE_HALF, y, r_w), 0.08, segments=8), metal)
        for sx in (1, -1):
            b.part("wheel", cylinder((sx * (GAUGE_HALF - 0.06), y, r_w), (sx * 0.79, y, r_w), r_w, segments=16),
                   metal)
            b.part("axle_box", cylinder((sx * 0.79, y, r_w), (sx * HUB_X, y, r_w), 0.12, segments=8), dark)
    span = spacing * (axles - 1) + 2 * r_w + 0.4
    for sx in (1, -1):
        b.part("bogie_frame", box((sx * 0.92, y_c, r_w + 0.3), (0.14, span, 0.3)), dark)
    z0 = r_w + 0.25
    b.part("bolster", box((0.0, y_c, (z0 + z_b) / 2 + 0.01), (1.7, 0.7, z_b - z0 + 0.02)), dark)
    return ys


def _pantograph(b: InstanceBuilder, rng, y: float, z_roof: float, diamond: bool, metal: Material,
                dark: Material) -> None:
    """A pantograph (m) on the roof at ``y``: base frame on insulators, a single arm (or a diamond frame,
    point-symmetric about its centre) and a head bar across x whose top centre is the keypoint."""
    b.part("pantograph_base", box((0.0, y, z_roof + 0.14), (1.1, 1.6, 0.08)), dark)
    for sx in (1, -1):
        for sy in (1, -1):
            foot = (sx * 0.45, y + sy * 0.65, z_roof - 0.02)
            b.part("insulator", cylinder(foot, (foot[0], foot[1], z_roof + 0.1), 0.06, segments=8), LAMP_WHITE)
    h = rng.uniform(0.9, 1.5)
    z0, head_z = z_roof + 0.18, z_roof + 0.18 + h
    if diamond:
        head_y = y
        for sx in (0.35, -0.35):
            for sy in (1, -1):
                knee = (sx, y + sy * 0.85, z0 + h / 2)
                b.part("arm", cylinder((sx, y, z0), knee, 0.025, segments=6), metal)
                b.part("arm", cylinder(knee, (sx, y, head_z - 0.03), 0.025, segments=6), metal)
    else:
        way = float(rng.choice([-1.0, 1.0]))
        knee, head_y = (0.0, y + way * rng.uniform(0.9, 1.2), z0 + h * 0.45), y - way * rng.uniform(-0.1, 0.2)
        b.part("arm", cylinder((0.0, y - way * 0.5, z0), knee, 0.04, segments=6), metal)
        b.part("arm", cylinder(knee, (0.0, head_y, head_z - 0.03), 0.03, segments=6), metal)
    hc, hs = (0.0, head_y, head_z), (rng.uniform(1.5, 1.9), 0.1, 0.06)
    b.part("pantograph_head", box(hc, hs), metal)
    b.keypoint("pantograph_top", box_corner(hc, hs, 0, 0, 1))


def _sides(b: InstanceBuilder, rng, sec: _Section, y0: float, y1: float, style: str, glass: Material,
           accent: Material, dark: Material) -> None:
    """Side windows (m) between ``y0`` and ``y1`` on both sides, a stripe and, on railcars, doors; the layout
    is centred on the body, so a body centred at y = 0 stays point-symmetric."""
    height = sec.z_top - sec.z_b
    z_win, h_win = sec.z_b + height * rng.uniform(0.55, 0.65), height * rng.uniform(0.25, 0.35)
    centre, span, pitch = (y0 + y1) / 2, y1 - y0, rng.uniform(1.6, 2.4)
    for _, sx in SIDES:
        x = sx * (sec.half + 0.004)
        b.part("stripe", box((x, centre, sec.z_b + height * 0.25), (0.008, span, height * 0.08)), accent)
        if style == "locomotive":  # cab side windows behind the nose, louvred grilles along the engine room
            b.part("window", box((x, y0 + 0.7, z_win), (0.008, 1.0, h_win)), glass)
            for k in range(3):
                b.part("grille", box((x, y0 + span * (0.35 + 0.2 * k), z_win), (0.008, span * 0.12, h_win)), dark)
            continue
        count = max(1, int((span - 1.0) / pitch))
        for k in range(count):
            b.part("window", box((x, centre + (k - (count - 1) / 2) * pitch, z_win), (0.008, pitch * 0.75, h_win)),
                   glass)
        for sy in (1, -1):
            door = (sx * (sec.half + 0.008), centre + sy * span * 0.3, sec.z_b + height * 0.45)
            b.part("door", box(door, (0.008, 1.3, height * 0.85)), dark)


def _back_end(b: InstanceBuilder, sec: _Section, y_end: float, dark: Material, metal: Material) -> None:
    """A flat back end (m) at ``y_end``: its face corners are the back keypoints, with a gangway door, two
    tail lamps and a coupler whose end face centre is the tail tip."""
    for side, sx in SIDES:
        b.keypoint(f"back_top_{side}", (sx * sec.half, y_end, sec.z_top))
        b.keypoint(f"back_bottom_{side}", (sx * sec.half, y_end, sec.z_b))
        b.part("tail_lamp", box((sx * sec.half * 0.7, y_end + 0.01, sec.z_b + 0.4), (0.25, 0.02, 0.15)),
               Material((0.8, 0.05, 0.05)))
    height = sec.z_top - sec.z_b
    b.part("gangway", box((0.0, y_end + 0.02, sec.z_b + height * 0.45), (0.9, 0.04, height * 0.8)), dark)
    cc, cs = (0.0, y_end + 0.25, sec.z_b - 0.05), (0.3, 0.5, 0.25)
    b.part("coupler", box(cc, cs), metal)
    b.keypoint("tail_tip", box_corner(cc, cs, 0, 1, 0))


def build_train(seed: int) -> Instance:
    """A rail vehicle built in metres (rail top z = 0, cab nose at -y), normalised by the builder."""
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("train", TRAIN_KEYPOINTS, seed)
    style = str(rng.choice(["streamliner", "locomotive", "double"], p=[0.4, 0.3, 0.3]))
    paint, accent = random_material(rng, "bright", textured=0.3), random_material(rng, "any", textured=0.2)
    glass, dark = random_material(rng, "glass", textured=0.0), random_material(rng, "dark", textured=0.1)
    metal, roof = random_material(rng, "metal", textured=0.0), random_material(rng, "metal", textured=0.3)
    half, z_b, r_w = rng.uniform(1.4, 1.6), rng.uniform(1.05, 1.3), rng.uniform(0.42, 0.5)
    z_top = z_b + rng.uniform(2.3, 2.8)
    sec = _Section(half, z_b, z_top, z_top + rng.uniform(0.15, 0.35), half * rng.uniform(0.6, 0.8))
    length = 2 * half * rng.uniform(4.5 if style == "double" else 3.5, 5.8)
    shape = _nose_shape(rng, style, sec, length)
    y_front, y_back = -length / 2 + shape.length, length / 2 - (shape.length if style == "double" else 0.0)
    front = _nose(b, sec, shape, -length / 2, -1, paint, glass, LAMP_WHITE)
    b.keypoint("nose_tip", front["tip"])
    for side, _ in SIDES:
        b.keypoint(f"windscreen_top_{side}", front[f"top_{side}"])
        b.keypoint(f"windscreen_bottom_{side}", front[f"low_{side}"])
        b.keypoint(f"front_bottom_{side}", front[f"bottom_{side}"])
    bc, bs = (0.0, (y_front + y_back) / 2, (z_b + z_top) / 2), (2 * half, y_back - y_front, z_top - z_b)
    b.part("body", box(bc, bs), paint)
    b.part("roof", convex_hull([p for y in (y_front, y_back) for p in sec.points(y)[2:]]), roof)
    _sides(b, rng, sec, y_front, y_back, style, glass, accent, dark)
    if style == "double":  # the same nose at the back: point-symmetric about the centre
        back = _nose(b, sec, shape, length / 2, 1, paint, glass, LAMP_WHITE)
        b.keypoint("tail_tip", back["tip"])
        for side, _ in SIDES:
            b.keypoint(f"back_top_{side}", back[f"top_{side}"])
            b.keypoint(f"back_bottom_{side}", back[f"bottom_{side}"])
        b.symmetry(Symmetry.discrete(2))
    else:
        _back_end(b, sec, length / 2, dark, metal)
    _running_gear(b, rng, style, sec, length, r_w, metal, dark)
    _roof_gear(b, rng, style == "double", sec, y_front, y_back, metal, dark)
    return b.build()


def _running_gear(b: InstanceBuilder, rng, style: str, sec: _Section, length: float, r_w: float,
                  metal: Material, dark: Material) -> None:
    """Two equal bogies (m) at equal distances from the centre with the outermost wheels' keypoints and an
    underframe box between them."""
    axles = 3 if style == "locomotive" and rng.random() < 0.5 else 2
    spacing = rng.uniform(2.1, 2.6) if axles == 2 else rng.uniform(1.8, 2.1)
    inset = max(length * rng.uniform(0.13, 0.18), spacing * (axles - 1) / 2 + r_w + 0.5)
    fronts = _bogie(b, -length / 2 + inset, axles, spacing, r_w, sec.z_b, metal, dark)
    backs = _bogie(b, length / 2 - inset, axles, spacing, r_w, sec.z_b, metal, dark)
    for side, sx in SIDES:
        b.keypoint(f"wheel_front_{side}", (sx * HUB_X, fronts[0], r_w))
        b.keypoint(f"wheel_back_{side}", (sx * HUB_X, backs[-1], r_w))
    gap = length - 2 * inset - spacing * (axles - 1) - 2 * r_w - 1.0
    if gap > 0.5:
        b.part("underframe", box((0.0, 0.0, sec.z_b - 0.3), (sec.half * 1.4, gap, 0.6)), dark)


def _roof_gear(b: InstanceBuilder, rng, double: bool, sec: _Section, y0: float, y1: float, metal: Material,
               dark: Material) -> None:
    """A pantograph (electric) or one or two roof boxes (diesel) over the body between ``y0`` and ``y1`` (m);
    on a double-ended car a diamond pantograph at the centre or roof boxes in pairs at +-y."""
    if rng.random() < 0.55:
        y = 0.0 if double else rng.uniform(y0 + 1.5, y1 - 1.5)
        _pantograph(b, rng, y, sec.z_roof, double, metal, dark)
        return
    for _ in range(int(rng.integers(1, 3))):
        size = (sec.roof_half * rng.uniform(1.0, 1.6), rng.uniform(1.5, 3.0), rng.uniform(0.25, 0.45))
        y = rng.uniform(y0 + size[1] / 2, y1 - size[1] / 2)
        for yc in (y, -y) if double else (y,):
            b.part("roof_box", box((0.0, yc, sec.z_roof + size[2] / 2 - 0.02), size), dark)
