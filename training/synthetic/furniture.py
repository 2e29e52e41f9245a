"""Procedural furniture with legs: chair, diningtable, sofa, bench, bed.

Builders work in metres with the floor at z = 0 and the front toward -y; ``InstanceBuilder.build`` then
normalises (see ``instance``). Leg layouts vary inside a category (3, 4, 5 or 6 legs, or a swivel /
pedestal base with 4-5 spokes), so the number of keypoints varies; names are fixed per category.
"""

from __future__ import annotations

import numpy as np

from starmap_ros.core.geometry import rot_x, rot_z
from starmap_ros.core.symmetry import Symmetry
from training.synthetic.instance import Instance, InstanceBuilder, random_material
from training.synthetic.shapes import Material, box, box_corner, convex_hull, cylinder

SIDES = (("left", 1.0), ("right", -1.0))  # the object's own left is +x (see instance.py)

# Leg slot -> position as fractions of the footprint's half extents (x, y).
LEG_SLOTS = {
    "front_left": (1.0, -1.0), "front_right": (-1.0, -1.0), "back_left": (1.0, 1.0),
    "back_right": (-1.0, 1.0), "front_center": (0.0, -1.0), "back_center": (0.0, 1.0),
    "mid_left": (1.0, 0.0), "mid_right": (-1.0, 0.0), "center": (0.0, 0.0),
}
CORNERS = ("front_left", "front_right", "back_left", "back_right")


def leg_names(slots) -> tuple[str, ...]:
    return tuple(f"leg_{s}_bottom" for s in slots)


def spoke_names(n: int) -> tuple[str, ...]:
    return tuple(f"spoke_{i}_end" for i in range(n))


def add_leg(b: InstanceBuilder, slot: str, top, bottom, radius: float, round_leg: bool,
            mat: Material) -> None:
    """One leg from ``top`` to ``bottom`` (3,); keypoint ``leg_<slot>_bottom`` at its bottom-face centre."""
    top, bottom = np.asarray(top, dtype=np.float64), np.asarray(bottom, dtype=np.float64)
    if round_leg:
        mesh = cylinder(bottom, top, radius, segments=8)
    else:
        square = np.array([[x, y, 0.0] for x in (-radius, radius) for y in (-radius, radius)])
        mesh = convex_hull(np.vstack([square + bottom, square + top]))
    b.part(f"leg_{slot}", mesh, mat)
    # A square leg's side lies up to sqrt(2) radii in front of its axis.
    b.keypoint(f"leg_{slot}_bottom", bottom, slack=1.5 * radius)


def add_legs(b: InstanceBuilder, rng, slots, half_x: float, half_y: float, top_z: float, radius: float,
             mat: Material, positions=None) -> None:
    """Legs at ``slots`` under a footprint of half extents (half_x, half_y), from ``top_z`` down to the floor.

    ``positions`` optionally overrides the slot fractions (e.g. legs on a circle under a round top). Legs may
    splay outward a little; the keypoint is at each leg's bottom-face centre.
    """
    round_leg = bool(rng.random() < 0.5)
    splay = rng.uniform(0.0, 0.06) if rng.random() < 0.4 else 0.0
    for slot in slots:
        fx, fy = LEG_SLOTS[slot] if positions is None else positions[slot]
        top = np.array([fx * half_x, fy * half_y, top_z])
        norm = max(np.hypot(fx, fy), 1e-9)
        bottom = np.array([top[0] + splay * fx / norm, top[1] + splay * fy / norm, 0.0])
        add_leg(b, slot, top, bottom, radius, round_leg, mat)


def add_spoke_base(b: InstanceBuilder, rng, n: int, reach: float, top_z: float, mat: Material) -> None:
    """A swivel / pedestal base: a column to ``top_z`` and ``n`` spokes; spoke 0 points to the front (-y)."""
    thick = rng.uniform(0.025, 0.045)
    column_r = rng.uniform(0.025, 0.05)
    b.part("column", cylinder((0, 0, thick * 0.5), (0, 0, top_z), column_r, segments=10), mat)
    for i in range(n):
        angle = -np.pi / 2 + 2 * np.pi * i / n
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        centre = direction * reach / 2 + [0, 0, thick / 2]
        b.part(f"spoke_{i}", box(centre, (reach, thick, thick), rotation=rot_z(angle)), mat)
        b.keypoint(f"spoke_{i}_end", direction * reach + [0, 0, thick / 2], slack=thick)


CHAIR_KEYPOINTS = (
    "seat_front_left", "seat_front_right", "seat_back_left", "seat_back_right", "back_top_left",
    "back_top_right", "arm_front_left", "arm_front_right",
    *leg_names(CORNERS + ("back_center", "center", "mid_left", "mid_right")), *spoke_names(5),
)
CHAIR_LAYOUTS = {3: ("front_left", "front_right", "back_center"), 4: CORNERS, 5: CORNERS + ("center",),
                 6: CORNERS + ("mid_left", "mid_right")}


def _chair_back(b: InstanceBuilder, rng, w: float, d: float, h: float, mat: Material) -> None:
    """A solid (maybe tilted) back panel, or two posts and a top rail; keypoints at the top front corners."""
    bw, bt, bh = w * rng.uniform(0.75, 1.0), rng.uniform(0.025, 0.06), rng.uniform(0.3, 0.6)
    tilt = rng.uniform(0.0, 0.25)
    rot = rot_x(-tilt)  # leans the top backwards (+y)
    pivot = np.array([0.0, d / 2 - bt / 2, h])
    if rng.random() < 0.7:
        size = np.array([bw, bt, bh])
        b.part("back", box(pivot + rot @ [0, 0, bh / 2], size, rotation=rot), mat)
        top_front = [pivot + rot @ [sx * bw / 2, -bt / 2, bh] for _, sx in SIDES]
    else:
        rail_h = rng.uniform(0.06, 0.15)
        for _, sx in SIDES:
            foot = pivot + [sx * (bw / 2 - bt / 2), 0, 0]
            b.part("back_post", cylinder(foot, foot + rot @ [0, 0, bh - rail_h / 2], bt / 2, segments=8), mat)
        size = np.array([bw, bt, rail_h])
        b.part("back_rail", box(pivot + rot @ [0, 0, bh - rail_h / 2], size, rotation=rot), mat)
        top_front = [pivot + rot @ [sx * bw / 2, -bt / 2, bh] for _, sx in SIDES]
    for (side, _), point in zip(SIDES, top_front):
        b.keypoint(f"back_top_{side}", point)


def build_chair(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("chair", CHAIR_KEYPOINTS, seed)
    frame = random_material(rng, str(rng.choice(["wood", "metal", "any"])))
    cushion = random_material(rng, "fabric") if rng.random() < 0.5 else frame
    w, d = rng.uniform(0.4, 0.6), rng.uniform(0.38, 0.55)
    t, h = rng.uniform(0.03, 0.08), rng.uniform(0.38, 0.5)
    centre, size = (0.0, 0.0, h - t / 2), (w, d, t)
    b.part("seat", box(centre, size), cushion)
    for side, sx in SIDES:
        b.keypoint(f"seat_front_{side}", box_corner(centre, size, sx, -1, 1))
        b.keypoint(f"seat_back_{side}", box_corner(centre, size, sx, 1, 1))
    _chair_back(b, rng, w, d, h, cushion if rng.random() < 0.5 else frame)
    if rng.random() < 0.3:
        aw, ah, at = rng.uniform(0.04, 0.08), rng.uniform(0.18, 0.28), rng.uniform(0.025, 0.05)
        for side, sx in SIDES:
            arm_c, arm_s = (sx * (w / 2 - aw / 2), 0.0, h + ah), (aw, d * 0.9, at)
            b.part("arm", box(arm_c, arm_s), frame)
            post = (sx * (w / 2 - aw / 2), -d * 0.35, h)
            b.part("arm_post", cylinder(post, (post[0], post[1], h + ah), aw / 3, segments=6), frame)
            b.keypoint(f"arm_front_{side}", box_corner(arm_c, arm_s, sx, -1, 1))
    radius = rng.uniform(0.015, 0.035)
    if rng.random() < 0.25:
        add_spoke_base(b, rng, int(rng.choice([4, 5])), rng.uniform(0.25, 0.35), h - t, frame)
    else:
        legs = CHAIR_LAYOUTS[int(rng.choice([3, 4, 5, 6], p=[0.12, 0.6, 0.12, 0.16]))]
        add_legs(b, rng, legs, w / 2 - radius, d / 2 - radius, h - t, radius, frame)
    return b.build()


TABLE_KEYPOINTS = (
    "top_front_left", "top_front_right", "top_back_left", "top_back_right", "top_front", "top_back",
    "top_left", "top_right", *leg_names(CORNERS + ("front_center", "back_center", "center")), *spoke_names(4),
)
_ROUND_TRIPOD = {"front_left": (np.sin(2.094), np.cos(2.094)), "front_right": (-np.sin(2.094), np.cos(2.094)),
                 "back_center": (0.0, 1.0)}


def build_diningtable(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("diningtable", TABLE_KEYPOINTS, seed)
    top_mat, leg_mat = random_material(rng, "wood"), random_material(rng, str(rng.choice(["wood", "metal"])))
    h, t, radius = rng.uniform(0.68, 0.78), rng.uniform(0.025, 0.06), rng.uniform(0.02, 0.045)
    base = rng.random()
    if rng.random() < 0.25:  # round top
        r = rng.uniform(0.45, 0.7)
        b.part("top", cylinder((0, 0, h - t), (0, 0, h), r, segments=16), top_mat)
        rim = {"top_front": (0, -r), "top_back": (0, r), "top_left": (r, 0), "top_right": (-r, 0)}
        for name, (x, y) in rim.items():
            b.keypoint(name, (x, y, h))
        half = (r - radius) * 0.75
        if base < 0.35:
            add_spoke_base(b, rng, 4, r * rng.uniform(0.45, 0.7), h - t, leg_mat)
            b.symmetry(Symmetry.discrete(4))  # a round top on 4 spokes 90 degrees apart
        elif base < 0.6:
            add_legs(b, rng, tuple(_ROUND_TRIPOD), half, half, h - t, radius, leg_mat,
                     positions=_ROUND_TRIPOD)  # 3-fold: not a symmetry the targets fold (k = 2 or 4)
        else:
            diag = {s: (fx / np.sqrt(2), fy / np.sqrt(2)) for s, (fx, fy) in LEG_SLOTS.items()}
            add_legs(b, rng, CORNERS, half, half, h - t, radius, leg_mat, positions=diag)
            b.symmetry(Symmetry.discrete(4))  # 4 legs on the diagonals of a round top
        return b.build()
    w = rng.uniform(0.8, 1.8)
    d = w * rng.uniform(0.45, 0.9)
    centre, size = (0.0, 0.0, h - t / 2), (w, d, t)
    b.part("top", box(centre, size), top_mat)
    for side, sx in SIDES:
        b.keypoint(f"top_front_{side}", box_corner(centre, size, sx, -1, 1))
        b.keypoint(f"top_back_{side}", box_corner(centre, size, sx, 1, 1))
    inset = rng.uniform(0.0, 0.08)
    half_x, half_y = w / 2 - radius - inset, d / 2 - radius - inset
    if base < 0.15:
        add_spoke_base(b, rng, 4, min(w, d) * rng.uniform(0.3, 0.45), h - t, leg_mat)
    elif base < 0.3:
        add_legs(b, rng, CORNERS + ("center",), half_x, half_y, h - t, radius, leg_mat)
    elif base < 0.45 and w > 1.2:
        add_legs(b, rng, CORNERS + ("front_center", "back_center"), half_x, half_y, h - t, radius, leg_mat)
    else:
        add_legs(b, rng, CORNERS, half_x, half_y, h - t, radius, leg_mat)
    # w > d always and every base above maps onto itself under a half turn (spokes at 0/90/180/270 degrees)
    b.symmetry(Symmetry.discrete(2))
    return b.build()


SOFA_KEYPOINTS = (
    "seat_front_left", "seat_front_right", "back_top_left", "back_top_right", "arm_front_top_left",
    "arm_front_top_right", "arm_back_top_left", "arm_back_top_right", "base_front_left", "base_front_right",
    "base_back_left", "base_back_right",
)


def build_sofa(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("sofa", SOFA_KEYPOINTS, seed)
    fabric = random_material(rng, "fabric", textured=0.7)
    w, d = rng.uniform(1.3, 2.3), rng.uniform(0.75, 0.98)
    foot_h, seat_h, back_h = rng.uniform(0.0, 0.12), rng.uniform(0.38, 0.46), rng.uniform(0.72, 0.95)
    foot_h = foot_h if foot_h > 0.02 else 0.0  # no floating base: either visible feet or none
    has_arms = rng.random() < 0.75
    aw = rng.uniform(0.1, 0.25) if has_arms else 0.0
    bt = rng.uniform(0.15, 0.28)
    base_c, base_s = (0.0, 0.0, foot_h + (seat_h - foot_h) / 2), (w, d, seat_h - foot_h)
    b.part("base", box(base_c, base_s), fabric)
    for side, sx in SIDES:
        b.keypoint(f"base_front_{side}", box_corner(base_c, base_s, sx, -1, -1))
        b.keypoint(f"base_back_{side}", box_corner(base_c, base_s, sx, 1, -1))
        b.keypoint(f"seat_front_{side}", (sx * (w / 2 - aw), -d / 2, seat_h))
    back_c, back_s = (0.0, d / 2 - bt / 2, (seat_h + back_h) / 2), (w - 2 * aw, bt, back_h - seat_h)
    b.part("back", box(back_c, back_s), fabric)
    for side, sx in SIDES:
        b.keypoint(f"back_top_{side}", box_corner(back_c, back_s, sx, -1, 1))
    if has_arms:
        arm_h = rng.uniform(seat_h + 0.12, min(back_h, seat_h + 0.3))
        for side, sx in SIDES:
            arm_c, arm_s = (sx * (w / 2 - aw / 2), 0.0, (seat_h + arm_h) / 2), (aw, d, arm_h - seat_h)
            b.part("arm", box(arm_c, arm_s), fabric)
            b.keypoint(f"arm_front_top_{side}", box_corner(arm_c, arm_s, sx, -1, 1))
            b.keypoint(f"arm_back_top_{side}", box_corner(arm_c, arm_s, sx, 1, 1))
    cushions = int(rng.integers(1, 4))
    cw, ch = (w - 2 * aw) / cushions, rng.uniform(0.02, 0.06)
    cushion_mat = fabric if rng.random() < 0.6 else random_material(rng, "fabric")
    for i in range(cushions):
        x = -w / 2 + aw + cw * (i + 0.5)
        b.part("cushion", box((x, -bt / 2, seat_h + ch / 2), (cw * 0.97, d - bt - 0.01, ch)), cushion_mat)
    if foot_h > 0.0:
        feet_mat = random_material(rng, "wood")
        for sx in (1, -1):
            for sy in (1, -1):
                r = 0.025
                p = (sx * (w / 2 - 0.06), sy * (d / 2 - 0.06), 0.0)
                b.part("foot", cylinder(p, (p[0], p[1], foot_h), r, segments=6), feet_mat)
    return b.build()


BENCH_KEYPOINTS = (
    "seat_front_left", "seat_front_right", "seat_back_left", "seat_back_right", "back_top_left",
    "back_top_right", "arm_front_left", "arm_front_right",
    *leg_names(CORNERS + ("front_center", "back_center")),
)


def build_bench(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("bench", BENCH_KEYPOINTS, seed)
    mat = random_material(rng, "wood")
    leg_mat = random_material(rng, str(rng.choice(["wood", "metal", "dark"])))
    w, d = rng.uniform(1.1, 2.0), rng.uniform(0.32, 0.5)
    t, h = rng.uniform(0.03, 0.07), rng.uniform(0.4, 0.48)
    centre, size = (0.0, 0.0, h - t / 2), (w, d, t)
    b.part("seat", box(centre, size), mat)
    for side, sx in SIDES:
        b.keypoint(f"seat_front_{side}", box_corner(centre, size, sx, -1, 1))
        b.keypoint(f"seat_back_{side}", box_corner(centre, size, sx, 1, 1))
    inset = rng.uniform(0.03, 0.15)
    if rng.random() < 0.3:  # two side panels as legs; their bottom corners are the leg keypoints
        pt = rng.uniform(0.03, 0.06)
        for side, sx in SIDES:
            pc, ps = (sx * (w / 2 - inset), 0.0, (h - t) / 2), (pt, d * 0.9, h - t)
            b.part("panel", box(pc, ps), leg_mat)
            for end, sy in (("front", -1), ("back", 1)):
                b.keypoint(f"leg_{end}_{side}_bottom", box_corner(pc, ps, sx, sy, -1))
    else:
        radius = rng.uniform(0.02, 0.04)
        slots = CORNERS + (("front_center", "back_center") if w > 1.5 and rng.random() < 0.6 else ())
        add_legs(b, rng, slots, w / 2 - inset, d / 2 - radius - 0.01, h - t, radius, leg_mat)
    if rng.random() >= 0.6:  # no back rest: seat and legs map onto themselves under a half turn
        b.symmetry(Symmetry.discrete(2))
    else:
        bh, bt = rng.uniform(0.25, 0.45), rng.uniform(0.025, 0.05)
        back_c, back_s = (0.0, d / 2 - bt / 2, h + bh / 2 + 0.04), (w * rng.uniform(0.9, 1.0), bt, bh)
        b.part("back", box(back_c, back_s), mat)
        for side, sx in SIDES:
            b.keypoint(f"back_top_{side}", box_corner(back_c, back_s, sx, -1, 1))
            post = (sx * (w / 2 - inset), d / 2 - bt / 2, h)
            b.part("back_post", cylinder(post, (post[0], post[1], h + 0.05), bt / 2, segments=6), leg_mat)
        if rng.random() < 0.5:
            for side, sx in SIDES:
                arm_c, arm_s = (sx * (w / 2 - 0.03), 0.0, h + 0.22), (0.05, d * 0.95, 0.03)
                b.part("arm", box(arm_c, arm_s), leg_mat)
                foot = np.array([arm_c[0], -d * 0.4, h])
                b.part("arm_post", cylinder(foot, foot + [0, 0, 0.21], 0.015, segments=6), leg_mat)
                b.keypoint(f"arm_front_{side}", box_corner(arm_c, arm_s, sx, -1, 1))
    return b.build()


BED_KEYPOINTS = (
    "headboard_top_left", "headboard_top_right", "footboard_top_left", "footboard_top_right",
    "mattress_front_left", "mattress_front_right", "bottom_front_left", "bottom_front_right",
    "bottom_back_left", "bottom_back_right",
)


def build_bed(seed: int) -> Instance:
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("bed", BED_KEYPOINTS, seed)
    frame, sheet = random_material(rng, str(rng.choice(["wood", "any"]))), random_material(rng, "fabric")
    w, length = rng.uniform(0.95, 1.9), rng.uniform(1.95, 2.2)
    leg_h, frame_h, mat_h = rng.uniform(0.0, 0.18), rng.uniform(0.12, 0.25), rng.uniform(0.15, 0.3)
    leg_h = leg_h if leg_h > 0.03 else 0.0  # no floating frame: either visible legs or none
    head_t = rng.uniform(0.04, 0.1)
    body_len = length - head_t
    frame_c, frame_s = (0.0, -head_t / 2, leg_h + frame_h / 2), (w, body_len, frame_h)
    b.part("frame", box(frame_c, frame_s), frame)
    top = leg_h + frame_h
    mat_c, mat_s = (0.0, -head_t / 2, top + mat_h / 2), (w - 0.04, body_len - 0.04, mat_h)
    b.part("mattress", box(mat_c, mat_s), sheet)
    head_h = top + mat_h + rng.uniform(0.25, 0.7)
    head_c, head_s = (0.0, length / 2 - head_t / 2, head_h / 2), (w + 0.04, head_t, head_h)
    b.part("headboard", box(head_c, head_s), frame)
    for side, sx in SIDES:
        b.keypoint(f"headboard_top_{side}", box_corner(head_c, head_s, sx, -1, 1))
        b.keypoint(f"mattress_front_{side}", box_corner(mat_c, mat_s, sx, -1, 1))
        b.keypoint(f"bottom_back_{side}", box_corner(head_c, head_s, sx, 1, -1))
    pillow = random_material(rng, "fabric")
    n_pillows = int(rng.integers(0, 3))
    for i in range(n_pillows):
        x = (i - (n_pillows - 1) / 2) * w / n_pillows
        centre = (x, length / 2 - head_t - 0.25, top + mat_h + 0.06)
        b.part("pillow", box(centre, (w / n_pillows * 0.8, 0.35, 0.12)), pillow)
    if rng.random() < 0.5:
        foot_t, foot_h = rng.uniform(0.04, 0.08), top + mat_h * rng.uniform(0.3, 1.4)
        foot_c, foot_s = (0.0, -length / 2 + foot_t / 2, foot_h / 2), (w + 0.04, foot_t, foot_h)
        b.part("footboard", box(foot_c, foot_s), frame)
        for side, sx in SIDES:
            b.keypoint(f"footboard_top_{side}", box_corner(foot_c, foot_s, sx, -1, 1))
            b.keypoint(f"bottom_front_{side}", box_corner(foot_c, foot_s, sx, -1, -1))
    elif leg_h > 0.0:
        s = rng.uniform(0.03, 0.06)
        for side, sx in SIDES:
            corner = np.array([sx * (w / 2 - s), -length / 2 + s, 0.0])
            b.part("leg", box(corner + [0, 0, leg_h / 2], (2 * s, 2 * s, leg_h)), frame)
            b.keypoint(f"bottom_front_{side}", corner + [sx * s, -s, 0.0])
            back = np.array([sx * (w / 2 - s), length / 2 - head_t - s, leg_h / 2])
            b.part("leg", box(back, (2 * s, 2 * s, leg_h)), frame)
    else:
        for side, sx in SIDES:
            b.keypoint(f"bottom_front_{side}", box_corner(frame_c, frame_s, sx, -1, -1))
    return b.build()
