"""Procedural household objects: bookshelf, cabinet, bottle, tvmonitor.

Same conventions as ``furniture``: metres, floor at z = 0, front toward -y, the object's own left at +x;
``InstanceBuilder.build`` normalises. Keypoint counts vary with shelves, legs, label, handle and stand.
"""

from __future__ import annotations

import numpy as np

from starmap_ros.core.symmetry import Symmetry
from training.synthetic.furniture import CORNERS, SIDES, add_legs, leg_names
from training.synthetic.instance import Instance, InstanceBuilder, random_material
from training.synthetic.shapes import box, box_corner, convex_hull, cylinder

MAX_SHELVES = 5
BOOKSHELF_KEYPOINTS = (
    "top_front_left", "top_front_right", "top_back_left", "top_back_right", "bottom_front_left",
    "bottom_front_right",
    *(f"shelf_{i}_front_{side}" for i in range(MAX_SHELVES) for side in ("left", "right")),
)


def _books(b: InstanceBuilder, rng, x0: float, x1: float, z: float, depth: float, max_h: float) -> None:
    """A row of books standing on a shelf from x0 to x1 at height z (no keypoints)."""
    x = x0 + rng.uniform(0.0, 0.05)
    while True:
        width = rng.uniform(0.02, 0.06)
        if x + width > x1 or rng.random() < 0.08:
            break
        height = max_h * rng.uniform(0.55, 0.95)
        d = depth * rng.uniform(0.6, 0.9)
        b.part("book", box((x + width / 2, depth / 2 - d / 2, z + height / 2), (width * 0.96, d, height)),
               random_material(rng, "bright", textured=0.2))
        x += width


def build_bookshelf(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("bookshelf", BOOKSHELF_KEYPOINTS, seed)
    mat = random_material(rng, str(rng.choice(["wood", "any"])))
    w, h, d = rng.uniform(0.6, 1.2), rng.uniform(0.8, 2.0), rng.uniform(0.25, 0.4)
    pt, plinth = rng.uniform(0.015, 0.03), rng.uniform(0.0, 0.08)
    for side, sx in SIDES:
        c, s = (sx * (w / 2 - pt / 2), 0.0, h / 2), (pt, d, h)
        b.part(f"side_{side}", box(c, s), mat)
        b.keypoint(f"top_front_{side}", box_corner(c, s, sx, -1, 1))
        b.keypoint(f"top_back_{side}", box_corner(c, s, sx, 1, 1))
        b.keypoint(f"bottom_front_{side}", box_corner(c, s, sx, -1, -1))
    inner = w - 2 * pt
    b.part("top", box((0, 0, h - pt / 2), (inner, d, pt)), mat)
    b.part("bottom", box((0, 0, plinth + pt / 2), (inner, d, pt)), mat)
    b.part("back", box((0, d / 2 - 0.005, h / 2), (inner, 0.01, h)), mat)
    n = int(rng.integers(1, MAX_SHELVES + 1))
    bottom_top, top_bottom = plinth + pt, h - pt
    gap = (top_bottom - bottom_top) / (n + 1)
    books = rng.random() < 0.6
    shelf_d = d - 0.01 - rng.uniform(0.0, 0.03)
    for i in range(n):
        z = bottom_top + gap * (i + 1)
        c, s = (0.0, d / 2 - 0.01 - shelf_d / 2, z - pt / 2), (inner, shelf_d, pt)
        b.part("shelf", box(c, s), mat)
        for side, sx in SIDES:
            b.keypoint(f"shelf_{i}_front_{side}", box_corner(c, s, sx, -1, 1))
    if books:
        for z in [bottom_top + gap * i for i in range(n + 1)]:
            _books(b, rng, -inner / 2, inner / 2, z, d - 0.01, gap - pt - 0.01)
    return b.build()


CABINET_KEYPOINTS = (
    *(f"{tb}_{fb}_{side}" for tb in ("top", "bottom") for fb in ("front", "back")
      for side in ("left", "right")),
    *leg_names(CORNERS),
)


def _cabinet_front(b: InstanceBuilder, rng, w: float, z0: float, z1: float, d: float) -> None:
    """Doors or drawers with handles on the front face (y = -d / 2); thin, so no keypoints of their own."""
    door_mat = random_material(rng, str(rng.choice(["wood", "any", "metal"])))
    handle_mat = random_material(rng, "metal", textured=0.0)
    gap = 0.006
    if rng.random() < 0.5:
        cols, rows = int(rng.integers(1, 3)), 1
    else:
        cols, rows = 1, int(rng.integers(2, 6))
    cw, rh = w / cols, (z1 - z0) / rows
    for c in range(cols):
        for r in range(rows):
            cx, cz = -w / 2 + cw * (c + 0.5), z0 + rh * (r + 0.5)
            b.part("door", box((cx, -d / 2 - 0.006, cz), (cw - 2 * gap, 0.012, rh - 2 * gap)), door_mat)
            hx = cx if rows > 1 else cx + (cw / 2 - 0.05) * (1 if c == 0 else -1)
            size = (0.05, 0.016, 0.015) if rows > 1 else (0.015, 0.016, 0.08)  # drawer bar / door bar
            b.part("handle", box((hx, -d / 2 - 0.02, cz), size), handle_mat)


def build_cabinet(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("cabinet", CABINET_KEYPOINTS, seed)
    mat = random_material(rng, str(rng.choice(["wood", "any", "metal"])))
    w, h, d = rng.uniform(0.4, 1.2), rng.uniform(0.5, 1.8), rng.uniform(0.35, 0.6)
    legs = rng.random() < 0.4
    leg_h = rng.uniform(0.06, 0.2) if legs else 0.0
    c, s = (0.0, 0.0, leg_h + (h - leg_h) / 2), (w, d, h - leg_h)
    b.part("body", box(c, s), mat)
    for tb, sz in (("top", 1), ("bottom", -1)):
        for fb, sy in (("front", -1), ("back", 1)):
            for side, sx in SIDES:
                b.keypoint(f"{tb}_{fb}_{side}", box_corner(c, s, sx, sy, sz))
    _cabinet_front(b, rng, w - 0.02, leg_h + 0.01, h - 0.01, d)
    if legs:
        radius = rng.uniform(0.015, 0.03)
        add_legs(b, rng, CORNERS, w / 2 - radius - 0.02, d / 2 - radius - 0.02, leg_h, radius,
                 random_material(rng, str(rng.choice(["metal", "dark", "wood"]))))
    return b.build()


BOTTLE_KEYPOINTS = (
    "top_center", "shoulder_front", "shoulder_back", "shoulder_left", "shoulder_right", "bottom_front",
    "bottom_back", "bottom_left", "bottom_right", "label_center", "handle_top", "handle_bottom",
)
_RIM = {"front": (0.0, -1.0), "back": (0.0, 1.0), "left": (1.0, 0.0), "right": (-1.0, 0.0)}


def _bottle_label(b: InstanceBuilder, rng, r: float, z0: float, z1: float) -> None:
    """A label wrapped over the front (-y) arc, standing just proud of the body; keypoint at its centre."""
    half = rng.uniform(0.5, 1.1)  # half the arc, radians
    angles = -np.pi / 2 + np.linspace(-half, half, 9)  # odd count: the middle point faces straight front
    rr = r * 1.015
    arc = np.stack([rr * np.cos(angles), rr * np.sin(angles)], axis=1)
    points = np.vstack([np.c_[arc, np.full(9, z0)], np.c_[arc, np.full(9, z1)]])
    b.part("label", convex_hull(points), random_material(rng, "bright", textured=0.8))
    b.keypoint("label_center", (0.0, -rr, (z0 + z1) / 2))
    b.feature("label", np.vstack([points, np.c_[arc, np.full(9, (z0 + z1) / 2)]]))


def build_bottle(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("bottle", BOTTLE_KEYPOINTS, seed)
    glass = random_material(rng, str(rng.choice(["glass", "any", "bright"])), textured=0.3)
    r, h = rng.uniform(0.03, 0.05), rng.uniform(0.12, 0.26)
    r0 = r * rng.uniform(0.85, 1.05)
    shoulder_h, neck_r, neck_h = rng.uniform(0.02, 0.07), r * rng.uniform(0.25, 0.5), rng.uniform(0.02, 0.08)
    b.part("body", cylinder((0, 0, 0), (0, 0, h), r0, radius1=r, segments=16), glass)
    b.part("shoulder", cylinder((0, 0, h), (0, 0, h + shoulder_h), r, radius1=neck_r, segments=16), glass)
    top = h + shoulder_h + neck_h
    b.part("neck", cylinder((0, 0, h + shoulder_h), (0, 0, top), neck_r, segments=12), glass)
    if rng.random() < 0.7:
        cap_h = rng.uniform(0.01, 0.025)
        b.part("cap", cylinder((0, 0, top), (0, 0, top + cap_h), neck_r * 1.15, segments=12),
               random_material(rng, "bright", textured=0.0))
        top += cap_h
    b.keypoint("top_center", (0.0, 0.0, top))
    for name, (fx, fy) in _RIM.items():
        b.keypoint(f"shoulder_{name}", (fx * r, fy * r, h))
        b.keypoint(f"bottom_{name}", (fx * r0, fy * r0, 0.0))
    breaking = []  # features that break the body's turn symmetry while in view
    if rng.random() < 0.7:
        z0 = h * rng.uniform(0.15, 0.35)
        _bottle_label(b, rng, max(r, r0), z0, z0 + h * rng.uniform(0.3, 0.55))
        breaking.append("label")
    if rng.random() < 0.2:  # a jug handle on the back
        t, z0, z1 = r * 0.25, h * rng.uniform(0.3, 0.45), h * rng.uniform(0.75, 0.95)
        y_out = max(r, r0) + r * rng.uniform(0.5, 0.9)
        b.part("handle", box((0, y_out - t / 2, (z0 + z1) / 2), (t, t, z1 - z0 + t)), glass)
        for z in (z0, z1):
            b.part("handle_arm", box((0, (r * 0.8 + y_out) / 2, z), (t, y_out - r * 0.8, t)), glass)
        b.keypoint("handle_top", (0.0, y_out, z1))
        b.keypoint("handle_bottom", (0.0, y_out, z0))
        b.feature("handle", [(0.0, y_out, z) for z in np.linspace(z0, z1, 5)])
        breaking.append("handle")
    b.symmetry(Symmetry.continuous("+".join(breaking)))  # every part is a body of revolution about z
    return b.build()


TV_KEYPOINTS = (
    "screen_top_left", "screen_top_right", "screen_bottom_left", "screen_bottom_right", "back_top_left",
    "back_top_right", "back_bottom_left", "back_bottom_right", "base_front_left", "base_front_right",
    "base_back_left", "base_back_right",
)


def build_tvmonitor(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("tvmonitor", TV_KEYPOINTS, seed)
    frame = random_material(rng, str(rng.choice(["dark", "metal", "any"])), textured=0.2)
    w = rng.uniform(0.5, 1.2)
    h, t, bezel = w * rng.uniform(0.5, 0.8), rng.uniform(0.02, 0.06), rng.uniform(0.01, 0.04)
    stand = rng.random() < 0.8
    base_h = rng.uniform(0.015, 0.03)
    z0 = base_h + rng.uniform(0.05, 0.2) if stand else 0.0
    c, s = (0.0, 0.0, z0 + h / 2), (w, t, h)
    b.part("frame", box(c, s), frame)
    for tb, sz in (("top", 1), ("bottom", -1)):
        for side, sx in SIDES:
            b.keypoint(f"screen_{tb}_{side}", box_corner(c, s, sx, -1, sz))
    b.part("screen", box((0, -t / 2 - 0.002, z0 + h / 2), (w - 2 * bezel, 0.004, h - 2 * bezel)),
           random_material(rng, str(rng.choice(["dark", "glass", "bright"])), textured=0.5))
    if rng.random() < 0.15:  # CRT: a tapered box behind the panel; its back face holds the back keypoints
        depth = w * rng.uniform(0.3, 0.5)
        shrink = rng.uniform(0.45, 0.7)
        front = [(sx * w * 0.45, t / 2, z0 + h / 2 + sz * h * 0.45) for sx in (1, -1) for sz in (1, -1)]
        back = [(sx * w * 0.45 * shrink, t / 2 + depth, z0 + h / 2 + sz * h * 0.45 * shrink)
                for sx in (1, -1) for sz in (1, -1)]
        b.part("crt", convex_hull(front + back), frame)
        back_points = {(side, tb): back[2 * i + j] for i, (side, _) in enumerate(SIDES)
                       for j, tb in enumerate(("top", "bottom"))}
    else:
        back_points = {(side, tb): box_corner(c, s, sx, 1, sz) for side, sx in SIDES
                       for tb, sz in (("top", 1), ("bottom", -1))}
    for (side, tb), point in back_points.items():
        b.keypoint(f"back_{tb}_{side}", point)
    if stand:
        bw, bd = w * rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.25)
        base_c, base_s = (0.0, 0.0, base_h / 2), (bw, bd, base_h)
        b.part("base", box(base_c, base_s), frame)
        neck_top = z0 + h * 0.4
        b.part("neck", box((0.0, t / 2 + 0.01, (base_h + neck_top) / 2), (w * 0.08, 0.02, neck_top)), frame)
        for side, sx in SIDES:
            b.keypoint(f"base_front_{side}", box_corner(base_c, base_s, sx, -1, 1))
            b.keypoint(f"base_back_{side}", box_corner(base_c, base_s, sx, 1, 1))
    return b.build()
