"""Procedural vehicles: car, bus, boat, aeroplane, bicycle.

Same conventions as ``furniture``: floor at z = 0, front (bow, nose, bonnet, front wheel) toward -y, the
object's own left at +x; ``InstanceBuilder.build`` normalises. Keypoint counts vary with the body style
(convertible, 2- or 3-axle bus, cabin and mast, engine count, rack and basket).
"""

from __future__ import annotations

import numpy as np

from training.synthetic.furniture import SIDES
from training.synthetic.instance import Instance, InstanceBuilder, random_material
from training.synthetic.shapes import Material, box, box_corner, convex_hull, cylinder

CAR_KEYPOINTS = (
    "wheel_front_left", "wheel_front_right", "wheel_back_left", "wheel_back_right", "front_light_left",
    "front_light_right", "rear_light_left", "rear_light_right", "roof_front_left", "roof_front_right",
    "roof_back_left", "roof_back_right", "mirror_left", "mirror_right",
)


def _wheel(b: InstanceBuilder, name: str, sx: float, y: float, x_out: float, radius: float, width: float,
           tire: Material, hub: Material) -> None:
    """A wheel on the side ``sx`` with its outer face at |x| = x_out; keypoint at the hub cap's centre."""
    inner, outer = (sx * (x_out - width), y, radius), (sx * x_out, y, radius)
    b.part("tire", cylinder(inner, outer, radius, segments=14), tire)
    cap = (sx * (x_out + 0.01), y, radius)
    b.part("hub", cylinder((sx * x_out, y, radius), cap, radius * 0.6, segments=10), hub)
    b.keypoint(name, cap)


def _car_cabin(b: InstanceBuilder, rng, length: float, w: float, z1: float, paint: Material,
               glass: Material) -> float:
    """Glass cabin with a painted roof (or a convertible's windshield); returns the windshield base y."""
    style = rng.choice(["sedan", "hatchback", "pickup", "convertible"], p=[0.45, 0.3, 0.15, 0.1])
    y_cf = -length / 2 + length * rng.uniform(0.25, 0.35)
    y_cb = {"sedan": length / 2 - length * rng.uniform(0.15, 0.25), "hatchback": length / 2 - length * 0.03,
            "pickup": y_cf + length * rng.uniform(0.25, 0.32), "convertible": y_cf}[style]
    roof_z = z1 + rng.uniform(0.35, 0.5)
    y_rf = y_cf + (rng.uniform(0.3, 0.4) if style == "pickup" else rng.uniform(0.35, 0.6))
    if style == "convertible":
        shield = [(sx * w / 2 * 0.85, y_cf + dy, z1) for sx in (1, -1) for dy in (0.0, 0.02)]
        shield += [(sx * w / 2 * 0.8, y_rf - 0.1 + dy, roof_z - 0.1) for sx in (1, -1) for dy in (0.0, 0.02)]
        b.part("windshield", convex_hull(shield), glass)
        for side, sx in SIDES:
            b.keypoint(f"roof_front_{side}", (sx * w / 2 * 0.8, y_rf - 0.1 + 0.02, roof_z - 0.1))
    else:
        y_rb = y_cb - {"sedan": rng.uniform(0.2, 0.45), "hatchback": rng.uniform(0.05, 0.15),
                       "pickup": rng.uniform(0.05, 0.1)}[style]
        cabin = [(sx * w / 2 * 0.9, y, z1) for sx in (1, -1) for y in (y_cf, y_cb)]
        cabin += [(sx * w / 2 * 0.8, y, roof_z) for sx in (1, -1) for y in (y_rf, y_rb)]
        b.part("cabin", convex_hull(cabin), glass)
        roof_c, roof_s = (0.0, (y_rf + y_rb) / 2, roof_z), (w * 0.81, y_rb - y_rf, 0.03)
        b.part("roof", box(roof_c, roof_s), paint)
        for side, sx in SIDES:
            b.keypoint(f"roof_front_{side}", box_corner(roof_c, roof_s, sx, -1, 1))
            b.keypoint(f"roof_back_{side}", box_corner(roof_c, roof_s, sx, 1, 1))
    return y_cf


def build_car(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("car", CAR_KEYPOINTS, seed)
    paint, glass = random_material(rng, "any", textured=0.3), random_material(rng, "glass", textured=0.0)
    tire, hub = random_material(rng, "dark", textured=0.0), random_material(rng, "metal", textured=0.0)
    length, w, rw = rng.uniform(3.6, 4.9), rng.uniform(1.6, 1.9), rng.uniform(0.28, 0.36)
    z0, z_mid = rw * 0.5, rw * 0.5 + rng.uniform(0.35, 0.45)
    z1 = z_mid + rng.uniform(0.1, 0.2)
    hood, trunk = length * rng.uniform(0.02, 0.06), length * rng.uniform(0.02, 0.06)
    lower = [(sx * w / 2 * 0.97, sy * length / 2 * 0.97, z0) for sx in (1, -1) for sy in (1, -1)]
    lower += [(sx * w / 2, sy * length / 2, z_mid) for sx in (1, -1) for sy in (1, -1)]
    lower += [(sx * w / 2 * 0.95, -length / 2 + hood, z1) for sx in (1, -1)]
    lower += [(sx * w / 2 * 0.95, length / 2 - trunk, z1) for sx in (1, -1)]
    b.part("body", convex_hull(lower), paint)
    for side, sx in SIDES:
        b.keypoint(f"front_light_{side}", (sx * w / 2 * 0.75, -length / 2, z_mid))
        b.keypoint(f"rear_light_{side}", (sx * w / 2 * 0.75, length / 2, z_mid))
    y_cf = _car_cabin(b, rng, length, w, z1, paint, glass)
    if rng.random() < 0.6:
        for side, sx in SIDES:
            mc, ms = (sx * (w / 2 + 0.06), y_cf + 0.15, z1 + 0.08), (0.12, 0.05, 0.09)
            b.part("mirror", box(mc, ms), paint)
            b.keypoint(f"mirror_{side}", box_corner(mc, ms, sx, 0, 0))
    width = rng.uniform(0.18, 0.25)
    for end, y in (("front", -length / 2 + length * rng.uniform(0.15, 0.2)),
                   ("back", length / 2 - length * rng.uniform(0.17, 0.22))):
        for side, sx in SIDES:
            _wheel(b, f"wheel_{end}_{side}", sx, y, w / 2 + 0.01, rw, width, tire, hub)
    return b.build()


BUS_KEYPOINTS = (
    *(f"{fb}_{tb}_{side}" for fb in ("front", "back") for tb in ("top", "bottom")
      for side in ("left", "right")),
    "wheel_front_left", "wheel_front_right", "wheel_mid_left", "wheel_mid_right", "wheel_back_left",
    "wheel_back_right", "mirror_left", "mirror_right",
)


def build_bus(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("bus", BUS_KEYPOINTS, seed)
    paint, glass = random_material(rng, "bright", textured=0.4), random_material(rng, "glass", textured=0.0)
    tire, hub = random_material(rng, "dark", textured=0.0), random_material(rng, "metal", textured=0.0)
    length, w, h = rng.uniform(8.0, 12.5), rng.uniform(2.4, 2.6), rng.uniform(2.8, 4.3)
    z0, rw = rng.uniform(0.3, 0.45), rng.uniform(0.45, 0.55)
    c, s = (0.0, 0.0, (z0 + h) / 2), (w, length, h - z0)
    b.part("body", box(c, s), paint)
    for fb, sy in (("front", -1), ("back", 1)):
        for tb, sz in (("top", 1), ("bottom", -1)):
            for side, sx in SIDES:
                b.keypoint(f"{fb}_{tb}_{side}", box_corner(c, s, sx, sy, sz))
    decks = 2 if h > 3.8 else 1
    band = rng.uniform(0.6, 0.9)
    for k in range(decks):
        zc = z0 + (h - z0) * (k + 0.62) / decks
        for _, sx in SIDES:
            b.part("windows", box((sx * (w / 2 + 0.005), 0.5, zc), (0.01, length * 0.8, band)), glass)
    b.part("windshield", box((0.0, -length / 2 - 0.005, z0 + (h - z0) * 0.62 / decks),
                             (w * 0.85, 0.01, band * 1.3)), glass)
    if rng.random() < 0.7:
        for side, sx in SIDES:
            mc, ms = (sx * (w / 2 + 0.15), -length / 2 - 0.1, h * 0.72), (0.3, 0.08, 0.3)
            b.part("mirror", box(mc, ms), paint)
            b.keypoint(f"mirror_{side}", box_corner(mc, ms, sx, 0, 0))
    axles = [("front", -length / 2 + length * rng.uniform(0.15, 0.22))]
    back_y = length / 2 - length * rng.uniform(0.15, 0.25)
    if rng.random() < 0.3:
        axles.append(("mid", back_y - rw * 2.3))
    axles.append(("back", back_y))
    width = rng.uniform(0.25, 0.35)
    for end, y in axles:
        for side, sx in SIDES:
            _wheel(b, f"wheel_{end}_{side}", sx, y, w / 2 + 0.01, rw, width, tire, hub)
    return b.build()


BOAT_KEYPOINTS = (
    "bow", "stern_left", "stern_right", "stern_bottom", "deck_mid_left", "deck_mid_right", "cabin_front_left",
    "cabin_front_right", "cabin_back_left", "cabin_back_right", "mast_top",
)


def build_boat(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("boat", BOAT_KEYPOINTS, seed)
    hull_mat = random_material(rng, "any", textured=0.5)
    length = 1.0
    w, hd = length * rng.uniform(0.28, 0.45), length * rng.uniform(0.1, 0.18)
    rise = length * rng.uniform(0.0, 0.06)
    ws = w / 2 * rng.uniform(0.6, 0.9)
    y_mid = length * rng.uniform(-0.05, 0.1)
    deck = [(0.0, -length / 2, hd + rise)]
    deck += [(sx * w / 2 * rng.uniform(0.55, 0.65), -length * 0.3, hd) for sx in (1, -1)]
    deck += [(sx * w / 2, y_mid, hd) for sx in (1, -1)] + [(sx * ws, length / 2, hd) for sx in (1, -1)]
    keel = [(sx * ws * 0.5, length / 2 * 0.95, 0.0) for sx in (1, -1)]
    keel += [(sx * w / 2 * 0.4, 0.0, 0.0) for sx in (1, -1)] + [(0.0, -length / 2 * 0.75, hd * 0.3)]
    b.part("hull", convex_hull(deck + keel), hull_mat)
    b.keypoint("bow", deck[0])
    b.keypoint("stern_bottom", (0.0, length / 2 * 0.95, 0.0))
    for side, sx in SIDES:
        b.keypoint(f"deck_mid_{side}", (sx * w / 2, y_mid, hd))
        b.keypoint(f"stern_{side}", (sx * ws, length / 2, hd))
    if rng.random() < 0.55:
        cw, cl = w * rng.uniform(0.45, 0.7), length * rng.uniform(0.2, 0.35)
        ch = length * rng.uniform(0.06, 0.14)
        cc, cs = (0.0, length * rng.uniform(-0.05, 0.15), hd + ch / 2), (cw, cl, ch)
        b.part("cabin", box(cc, cs), random_material(rng, "any", textured=0.3))
        for side, sx in SIDES:
            b.keypoint(f"cabin_front_{side}", box_corner(cc, cs, sx, -1, 1))
            b.keypoint(f"cabin_back_{side}", box_corner(cc, cs, sx, 1, 1))
    if rng.random() < 0.4:
        mast_y, mast_h, r = -length * rng.uniform(0.0, 0.15), length * rng.uniform(0.6, 1.1), length * 0.008
        top = (0.0, mast_y, hd + mast_h)
        mast_mat = random_material(rng, "metal", textured=0)
        b.part("mast", cylinder((0.0, mast_y, hd), top, r, segments=6), mast_mat)
        b.keypoint("mast_top", top, slack=r)
        boom_y = mast_y + length * rng.uniform(0.3, 0.45)
        sail = [(dx, mast_y + r, z) for dx in (-0.002, 0.002) for z in (hd + 0.05, hd + mast_h * 0.95)]
        sail += [(dx, boom_y, hd + 0.05) for dx in (-0.002, 0.002)]
        b.part("sail", convex_hull(sail), random_material(rng, "fabric", textured=0.2))
    return b.build()


PLANE_KEYPOINTS = (
    "nose_tip", "tail_end", "wing_left_tip", "wing_right_tip", "stab_left_tip", "stab_right_tip", "fin_top",
    "engine_left_inner_front", "engine_right_inner_front", "engine_left_outer_front",
    "engine_right_outer_front",
)


def _wing(b: InstanceBuilder, name: str, sx: float, y_le: float, chord: float, span: float, sweep: float,
          z: float, thick: float, mat: Material) -> np.ndarray:
    """A tapered swept wing on side ``sx`` from the root (x = 0); returns the tip's leading-edge top point."""
    tip_chord, lift = chord * 0.4, span * 0.05
    root = [(0.0, y, z + dz) for y in (y_le, y_le + chord) for dz in (-thick / 2, thick / 2)]
    tip_le = np.array([sx * span, y_le + sweep, z + lift + thick / 4])
    tip = [(sx * span, y_le + sweep + dy, z + lift + dz)
           for dy in (0.0, tip_chord) for dz in (-thick / 4, thick / 4)]
    b.part(name, convex_hull(root + tip), mat)
    return tip_le


def build_aeroplane(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("aeroplane", PLANE_KEYPOINTS, seed)
    body = random_material(rng, str(rng.choice(["metal", "any"])), 0.3)
    accent = random_material(rng, "any", 0.3)
    length, rf = 1.0, rng.uniform(0.04, 0.07)
    nose, tail = length * rng.uniform(0.08, 0.15), length * rng.uniform(0.15, 0.25)
    y0, y1 = -length / 2 + nose, length / 2 - tail
    b.part("fuselage", cylinder((0, y0, 0), (0, y1, 0), rf, segments=12), body)
    b.part("nose", cylinder((0, y0, 0), (0, -length / 2, 0), rf, radius1=rf * 0.15, segments=12), body)
    b.part("tail_cone", cylinder((0, y1, 0), (0, length / 2, 0), rf, radius1=rf * 0.3, segments=12), body)
    b.keypoint("nose_tip", (0.0, -length / 2, 0.0))
    b.keypoint("tail_end", (0.0, length / 2, 0.0))
    span, chord = length * rng.uniform(0.4, 0.6), length * rng.uniform(0.14, 0.24)
    sweep, y_le = chord * rng.uniform(0.0, 1.2), -length * rng.uniform(0.0, 0.08) - chord / 2
    zw = rf * float(rng.choice([-0.6, 0.0, 0.6]))
    for side, sx in SIDES:
        tip = _wing(b, "wing", sx, y_le, chord, span, sweep, zw, rf * 0.4, body)
        b.keypoint(f"wing_{side}_tip", tip)
    s_span, s_chord = span * rng.uniform(0.3, 0.45), chord * rng.uniform(0.4, 0.6)
    for side, sx in SIDES:
        tip = _wing(b, "stabiliser", sx, length / 2 - s_chord * 1.3, s_chord, s_span, s_chord * 0.6, rf * 0.3,
                    rf * 0.25, accent)
        b.keypoint(f"stab_{side}_tip", tip)
    fin_h, fin_t = length * rng.uniform(0.1, 0.18), rf * 0.25
    fin_le = length / 2 - s_chord * 1.5
    fin = [(dx, y, rf * 0.2) for dx in (-fin_t / 2, fin_t / 2) for y in (fin_le, length / 2 - 0.01)]
    fin_top = (0.0, fin_le + s_chord * 0.9, rf + fin_h)
    fin += [(dx, y, rf + fin_h) for dx in (-fin_t / 4, fin_t / 4)
            for y in (fin_top[1], fin_top[1] + s_chord * 0.5)]
    b.part("fin", convex_hull(fin), accent)
    b.keypoint("fin_top", fin_top, slack=fin_t / 4)
    engines = int(rng.choice([0, 2, 4], p=[0.25, 0.5, 0.25]))
    er, el = rf * rng.uniform(0.35, 0.5), chord * rng.uniform(0.5, 0.8)
    slots = [("inner", 0.35)] + ([("outer", 0.68)] if engines == 4 else [])
    for ring, frac in slots if engines else []:
        for side, sx in SIDES:
            front = np.array([sx * span * frac, y_le + sweep * frac - el * 0.4, zw - rf * 0.2 - er * 0.9])
            b.part("engine", cylinder(front, front + [0, el, 0], er, segments=10), accent)
            b.keypoint(f"engine_{side}_{ring}_front", front)
    return b.build()


BICYCLE_KEYPOINTS = (
    "wheel_front_left", "wheel_front_right", "wheel_back_left", "wheel_back_right", "handle_left",
    "handle_right", "seat_front", "seat_back", "pedal_left", "pedal_right", "rack_back_end",
    "basket_front_top",
)


def _bike_wheel(b: InstanceBuilder, rng, end: str, y: float, radius: float, tire: Material, metal: Material,
                disc: bool) -> None:
    """Tyre as a ring of boxes, spokes or a disc, and a hub whose two caps are the wheel keypoints."""
    n = 16
    seg = 2 * np.pi * radius / n * 1.05
    for i in range(n):
        a = 2 * np.pi * (i + 0.5) / n
        centre = (0.0, y + radius * np.cos(a), radius + radius * np.sin(a))
        c, s = np.cos(a + np.pi / 2), np.sin(a + np.pi / 2)
        rot = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])  # segment tangent to the rim
        b.part("tyre", box(centre, (0.03, seg, 0.035), rotation=rot), tire)
    if disc:
        b.part("disc", cylinder((-0.008, y, radius), (0.008, y, radius), radius * 0.93, segments=16), metal)
    else:
        for i in range(int(rng.integers(3, 7))):
            a = np.pi * i / 3 + rng.uniform(0, 0.3)
            c, s = np.cos(a), np.sin(a)
            rot = np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
            b.part("spoke", box((0.0, y, radius), (0.004, radius * 1.9, 0.004), rotation=rot), metal)
    hub = 0.05
    b.part("hub", cylinder((-hub, y, radius), (hub, y, radius), 0.02, segments=8), metal)
    for side, sx in SIDES:
        b.keypoint(f"wheel_{end}_{side}", (sx * hub, y, radius))


def _bike_controls(b: InstanceBuilder, rng, bb: np.ndarray, seat_top: np.ndarray, head_top: np.ndarray,
                   tube: float, metal: Material, dark: Material) -> tuple[float, float]:
    """Saddle, handlebar and pedals with their keypoints; returns the bar's (y, z)."""
    saddle_z = seat_top[2] + rng.uniform(0.08, 0.2)
    post_top = np.array([0.0, seat_top[1] + 0.02, saddle_z])
    b.part("seat_post", cylinder(seat_top, post_top, tube * 0.8, segments=6), metal)
    sy, st = post_top[1], 0.05
    saddle = [(sx * 0.025, sy - 0.14, saddle_z + dz) for sx in (1, -1) for dz in (0, st)]
    saddle += [(sx * 0.08, sy + 0.1, saddle_z + dz) for sx in (1, -1) for dz in (0, st)]
    b.part("saddle", convex_hull(saddle), dark)
    b.keypoint("seat_front", (0.0, sy - 0.14, saddle_z + st))
    b.keypoint("seat_back", (0.0, sy + 0.1, saddle_z + st))
    bar_z, half_bar = head_top[2] + rng.uniform(0.05, 0.12), rng.uniform(0.22, 0.3)
    bar_y = head_top[1] + rng.uniform(-0.02, 0.08)
    b.part("stem", cylinder(head_top, (0.0, bar_y, bar_z), tube, segments=6), metal)
    b.part("bar", cylinder((-half_bar, bar_y, bar_z), (half_bar, bar_y, bar_z), 0.012, segments=6), metal)
    for side, sx in SIDES:
        b.part("grip", cylinder((sx * (half_bar - 0.1), bar_y, bar_z), (sx * half_bar, bar_y, bar_z), 0.017,
                                segments=6), dark)
        b.keypoint(f"handle_{side}", (sx * half_bar, bar_y, bar_z))
    crank, phase = rng.uniform(0.16, 0.18), rng.uniform(0, 2 * np.pi)
    for (side, sx), a in zip(SIDES, (phase, phase + np.pi)):
        pedal = bb + [0.0, crank * np.sin(a), crank * np.cos(a)]
        b.part("crank", cylinder(bb + [sx * 0.04, 0, 0], pedal + [sx * 0.05, 0, 0], 0.01, segments=6), metal)
        pc, ps = pedal + [sx * 0.09, 0, 0], (0.08, 0.09, 0.025)
        b.part("pedal", box(pc, ps), dark)
        b.keypoint(f"pedal_{side}", box_corner(pc, ps, sx, 0, 0))
    return bar_y, bar_z


def build_bicycle(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("bicycle", BICYCLE_KEYPOINTS, seed)
    frame, tire = random_material(rng, "bright", textured=0.2), random_material(rng, "dark", textured=0.0)
    metal, dark = random_material(rng, "metal", textured=0.0), random_material(rng, "dark", textured=0.0)
    radius, base = rng.uniform(0.31, 0.36), rng.uniform(0.95, 1.1)
    front_y, back_y = -base / 2, base / 2
    disc = rng.random() < 0.15
    for end, y in (("front", front_y), ("back", back_y)):
        _bike_wheel(b, rng, end, y, radius, tire, metal, disc)
    bb = np.array([0.0, back_y - rng.uniform(0.4, 0.45), 0.28])
    seat_top = bb + [0.0, rng.uniform(0.12, 0.18), rng.uniform(0.5, 0.6)]
    head_top = np.array([0.0, front_y + rng.uniform(0.1, 0.15), rng.uniform(0.85, 1.0)])
    head_bottom = head_top + [0.0, 0.05, -0.18]
    tube = rng.uniform(0.014, 0.022)
    top_target = head_bottom if rng.random() < 0.25 else head_top  # step-through frames drop the top tube
    for p0, p1 in ((seat_top, top_target), (bb, head_bottom), (bb, seat_top), (head_bottom, head_top)):
        b.part("tube", cylinder(p0, p1, tube, segments=6), frame)
    for sx in (1, -1):
        rear = np.array([sx * 0.05, back_y, radius])
        b.part("stay", cylinder(bb + [sx * 0.03, 0, 0], rear, tube * 0.7, segments=6), frame)
        b.part("stay", cylinder(seat_top + [sx * 0.02, 0, 0], rear, tube * 0.7, segments=6), frame)
        b.part("fork", cylinder(head_bottom + [sx * 0.03, 0, 0], (sx * 0.05, front_y, radius), tube * 0.8,
                                segments=6), frame)
    bar_y, bar_z = _bike_controls(b, rng, bb, seat_top, head_top, tube, metal, dark)
    if rng.random() < 0.3:
        rc, rs = (0.0, back_y, radius * 2 + 0.06), (0.14, radius * 1.2, 0.02)
        b.part("rack", box(rc, rs), metal)
        strut = cylinder((0, back_y, radius), (0, back_y + 0.1, radius * 2 + 0.05), 0.008, segments=6)
        b.part("rack_strut", strut, metal)
        b.keypoint("rack_back_end", box_corner(rc, rs, 0, 1, 1))
    if rng.random() < 0.2:
        kc, ks = (0.0, bar_y - 0.2, bar_z - 0.12), (0.3, 0.25, 0.2)
        b.part("basket", box(kc, ks), random_material(rng, "wood", textured=0.8))
        b.keypoint("basket_front_top", box_corner(kc, ks, 0, -1, 1))
    return b.build()
