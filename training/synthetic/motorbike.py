"""Procedural motorbike: two thick tyred wheels, fork, handlebar, tank, seat, engine and optional extras.

Same conventions as ``vehicles``: builder units are metres, the ground at z = 0, the front wheel and the
headlight toward -y, the rider's (the bike's own) left at +x; ``InstanceBuilder.build`` normalises, so the
wheelbase (about 1.3 - 1.55 m, wheel radius about 0.3 m) becomes the largest side. Keypoints follow the
Pascal3D+ motorbike (hubs, handle ends, seat, headlight) plus the footrests and the silencer's end. Keypoint
counts vary with the exhaust (right, twin or none); a fairing with a screen, mirrors, mudguards and a rear
box are look-only variants. A motorbike has no symmetry about its up axis (the default ``NO_SYMMETRY``).
"""

from __future__ import annotations

import numpy as np

from starmap_ros.core.geometry import rot_x
from training.synthetic.furniture import SIDES
from training.synthetic.instance import Instance, InstanceBuilder, random_material
from training.synthetic.shapes import Material, box, box_corner, convex_hull, cylinder

MOTORBIKE_KEYPOINTS = (
    "wheel_front_left", "wheel_front_right", "wheel_back_left", "wheel_back_right", "handle_left",
    "handle_right", "seat_front", "seat_back", "headlight", "footrest_left", "footrest_right",
    "exhaust_back_end",
)


def _arc(b: InstanceBuilder, name: str, y: float, z: float, radius: float, angles, width: float,
         thick: float, mat: Material) -> None:
    """Boxes tangent to the circle of ``radius`` about (y, z) in the y-z plane, one per angle (radians,
    0 toward +y, pi / 2 up), ``width`` along x, ``thick`` radially, each as long as its share of the arc."""
    angles = np.asarray(angles, dtype=np.float64)
    step = float(np.min(np.diff(angles))) if len(angles) > 1 else 0.5
    seg = (radius + thick / 2) * step * 1.02
    for a in angles:
        centre = (0.0, y + radius * np.cos(a), z + radius * np.sin(a))
        b.part(name, box(centre, (width, seg, thick), rotation=rot_x(a + np.pi / 2)), mat)


def _moto_wheel(b: InstanceBuilder, rng, end: str, y: float, radius: float, tyre_w: float, hub_x: float,
                tyre: Material, metal: Material) -> None:
    """A wheel (m) at (0, y, radius): tyre ring, cast or wire-spoked rim and a hub whose two end caps, at
    x = +-hub_x, are the wheel keypoints; a front wheel gets a brake disc."""
    tread = radius * rng.uniform(0.28, 0.36)  # tyre wall height: a motorbike's fat tyre
    _arc(b, "tyre", y, radius, radius - tread / 2, 2 * np.pi * (np.arange(20) + 0.5) / 20, tyre_w, tread, tyre)
    rim_r = radius - tread * 0.9
    if rng.random() < 0.7:  # cast wheel: a disc and a few thick spokes
        b.part("rim", cylinder((-0.02, y, radius), (0.02, y, radius), rim_r, segments=20), metal)
    else:
        for i in range(8):
            rot = rot_x(np.pi * i / 8)
            b.part("spoke", box((0.0, y, radius), (0.006, rim_r * 2, 0.006), rotation=rot), metal)
        _arc(b, "rim", y, radius, radius - tread - 0.01, 2 * np.pi * np.arange(16) / 16, 0.05, 0.02, metal)
    if end == "front":
        b.part("brake_disc", cylinder((0.06, y, radius), (0.07, y, radius), rim_r * 0.55, segments=16), metal)
    b.part("hub", cylinder((-hub_x, y, radius), (hub_x, y, radius), 0.035, segments=10), metal)
    for side, sx in SIDES:
        b.keypoint(f"wheel_{end}_{side}", (sx * hub_x, y, radius))


def _front_end(b: InstanceBuilder, rng, y_f: float, radius: float, fork_x: float, metal: Material,
               dark: Material) -> tuple[np.ndarray, np.ndarray]:
    """Raked fork (m) from the front axle up to the top yoke, handlebar with grips (handle keypoints at the
    grip ends) and optional mirrors; returns the top yoke point and the unit fork direction (up the fork)."""
    rake, length = np.radians(rng.uniform(22, 32)), rng.uniform(0.68, 0.82)
    up = np.array([0.0, np.sin(rake), np.cos(rake)])
    top = np.array([0.0, y_f, radius]) + length * up
    for sx in (1, -1):
        b.part("fork", cylinder((sx * fork_x, y_f, radius), top + [sx * fork_x, 0, 0], 0.032, segments=8), metal)
    b.part("yoke", box(top - 0.02 * up, (2 * fork_x + 0.08, 0.09, 0.04)), metal)
    bar = top + [0.0, rng.uniform(0.0, 0.14), rng.uniform(0.03, 0.2)]
    half = rng.uniform(0.3, 0.4)
    b.part("riser", cylinder(top, bar, 0.02, segments=6), metal)
    b.part("bar", cylinder(bar - [half, 0, 0], bar + [half, 0, 0], 0.012, segments=8), metal)
    for side, sx in SIDES:
        outer = bar + [sx * half, 0.0, 0.0]
        b.part("grip", cylinder(outer - [sx * 0.12, 0, 0], outer, 0.019, segments=8), dark)
        b.keypoint(f"handle_{side}", outer)
    if rng.random() < 0.6:
        for sx in (1, -1):
            foot = bar + [sx * (half - 0.1), 0.0, 0.0]
            head = foot + [sx * 0.06, 0.03, 0.24]
            b.part("mirror_stalk", cylinder(foot, head, 0.007, segments=6), metal)
            b.part("mirror", box(head + [sx * 0.03, 0, 0.02], (0.12, 0.02, 0.07)), dark)
    return top, up


def _body(b: InstanceBuilder, rng, top: np.ndarray, y_b: float, paint: Material,
          dark: Material, metal: Material) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tank, seat (seat keypoints on its top centre line), tail, engine block, frame and rear shock, in
    metres; returns the engine's centre and size, the swingarm pivot and the seat's back keypoint."""
    z_tank, tank_w = top[2] + rng.uniform(-0.06, 0.03), rng.uniform(0.3, 0.42) / 2
    y0, y1 = top[1] + 0.03, top[1] + rng.uniform(0.45, 0.6)
    tank = [(sx * tank_w * 0.6, y0, z_tank - dz) for sx in (1, -1) for dz in (0.03, 0.24)]
    tank += [(sx * tank_w, (y0 + y1) / 2, z_tank - dz) for sx in (1, -1) for dz in (0.0, 0.3)]
    tank += [(sx * tank_w * 0.55, y1, z_tank - dz) for sx in (1, -1) for dz in (0.1, 0.3)]
    b.part("tank", convex_hull(tank), paint)
    z_seat, seat_len = z_tank - rng.uniform(0.1, 0.2), rng.uniform(0.45, 0.65)
    rise, seat_w = rng.uniform(0.0, 0.12), rng.uniform(0.22, 0.32) / 2
    y_sb = y1 + seat_len
    seat = [(sx * seat_w * 0.7, y1 - 0.02, z_seat - dz) for sx in (1, -1) for dz in (0.0, 0.09)]
    seat += [(sx * seat_w, y1 + seat_len * 0.35, z_seat - dz) for sx in (1, -1) for dz in (0.0, 0.09)]
    seat += [(sx * seat_w * 0.6, y_sb, z_seat + rise - dz) for sx in (1, -1) for dz in (0.0, 0.07)]
    b.part("seat", convex_hull(seat), dark)
    b.keypoint("seat_front", (0.0, y1 - 0.02, z_seat))
    b.keypoint("seat_back", (0.0, y_sb, z_seat + rise))
    tail = [(sx * seat_w * 0.8, y1, z_seat - dz) for sx in (1, -1) for dz in (0.08, 0.3)]
    tail += [(sx * seat_w * 0.5, y_sb + 0.04, z_seat + rise - dz) for sx in (1, -1) for dz in (0.06, 0.16)]
    b.part("tail", convex_hull(tail), paint)
    b.part("tail_light", box((0.0, y_sb + 0.05, z_seat + rise - 0.11), (0.12, 0.03, 0.05)),
           Material((0.8, 0.05, 0.05)))
    e_size = np.array([rng.uniform(0.3, 0.42), rng.uniform(0.38, 0.5), rng.uniform(0.34, 0.44)])
    e_centre = np.array([0.0, (top[1] + y_b) / 2 - rng.uniform(0.05, 0.15), 0.16 + e_size[2] / 2])
    b.part("engine", box(e_centre, e_size), metal)
    head_c = e_centre + [0.0, -e_size[1] * 0.2, e_size[2] * 0.55]
    b.part("cylinder_head", box(head_c, e_size * [0.8, 0.45, 0.5], rotation=rot_x(-0.45)), dark)
    pivot = np.array([0.0, e_centre[1] + e_size[1] / 2 + 0.03, e_centre[2] + e_size[2] * 0.2])
    for sx in (1, -1):  # frame spars from the steering head to the swingarm pivot
        b.part("frame", cylinder(top + [sx * 0.08, 0.04, -0.12], pivot + [sx * 0.1, -0.03, 0.05], 0.025,
                                 segments=6), paint)
    b.part("shock", cylinder(pivot + [0, 0.12, 0.02], (0.0, y1 + 0.12, z_seat - 0.12), 0.03, segments=6), dark)
    return e_centre, e_size, pivot, np.array([0.0, y_sb, z_seat + rise])


def _exhaust(b: InstanceBuilder, rng, e_centre: np.ndarray, e_size: np.ndarray, y_b: float, out_x: float,
             metal: Material) -> None:
    """Header pipe and silencer (m) on the right (-x), or on both sides, or none; the keypoint is the right
    silencer's end cap centre."""
    style = rng.choice(["right", "twin", "none"], p=[0.6, 0.25, 0.15])
    if style == "none":  # an electric bike or an exhaust hidden under the engine
        return
    for sx in (-1, 1) if style == "twin" else (-1,):
        front = e_centre + [sx * 0.06, -e_size[1] / 2, -e_size[2] * 0.2]
        bend = np.array([sx * out_x, e_centre[1] + e_size[1] / 2, 0.22])
        b.part("header", cylinder(front, bend, 0.025, segments=6), metal)
        r, end = rng.uniform(0.05, 0.07), np.array([sx * out_x, y_b + rng.uniform(-0.1, 0.08), 0.0])
        end[2] = bend[2] + rng.uniform(0.1, 0.3)
        b.part("silencer", cylinder(bend, end, r, radius1=r * 0.8, segments=10), metal)
        if sx == -1:
            b.keypoint("exhaust_back_end", end)


def _fairing(b: InstanceBuilder, rng, top: np.ndarray, light: np.ndarray, paint: Material) -> None:
    """A sports fairing (m) around the steering head behind the headlight, with a tinted screen on top."""
    w = rng.uniform(0.2, 0.26)
    y_n, z_l = light[1] + 0.02, light[2]
    shell = [(sx * w * 0.55, y_n, z_l + dz) for sx in (1, -1) for dz in (-0.12, 0.1)]
    shell += [(sx * w, top[1] + 0.12, z) for sx in (1, -1) for z in (top[2] + 0.04, top[2] - 0.42)]
    b.part("fairing", convex_hull(shell), paint)
    screen = [(sx * w * 0.5, y_n + dy, z_l + 0.1) for sx in (1, -1) for dy in (0.0, 0.015)]
    screen += [(sx * w * 0.6, top[1] + 0.02 + dy, top[2] + rng.uniform(0.12, 0.25)) for sx in (1, -1)
               for dy in (0.0, 0.015)]
    b.part("screen", convex_hull(screen), random_material(rng, "glass", textured=0.0))


def build_motorbike(seed: int) -> Instance:
    """A motorbike built in metres (ground z = 0, front wheel at -y), normalised by the builder."""
    rng = np.random.default_rng(seed)
    b = InstanceBuilder("motorbike", MOTORBIKE_KEYPOINTS, seed)
    paint, tyre = random_material(rng, "bright", textured=0.3), random_material(rng, "dark", textured=0.0)
    metal, dark = random_material(rng, "metal", textured=0.0), random_material(rng, "dark", textured=0.2)
    radius, base = rng.uniform(0.29, 0.34), rng.uniform(1.3, 1.55)
    y_f, y_b = -base / 2, base / 2
    front_w, back_w = rng.uniform(0.1, 0.13), rng.uniform(0.14, 0.2)
    fork_x, arm_x = front_w / 2 + 0.035, back_w / 2 + 0.03
    _moto_wheel(b, rng, "front", y_f, radius, front_w, fork_x + 0.045, tyre, metal)
    _moto_wheel(b, rng, "back", y_b, radius, back_w, arm_x + 0.045, tyre, metal)
    top, up = _front_end(b, rng, y_f, radius, fork_x, metal, dark)
    mount, light_r = top - 0.14 * up, rng.uniform(0.06, 0.09)  # a lamp bucket from the fork forward
    light = mount - [0.0, rng.uniform(0.12, 0.18), 0.0]
    b.part("headlight", cylinder(mount, light, light_r * 0.7, radius1=light_r, segments=12),
           Material((1.0, 0.95, 0.8)))
    b.keypoint("headlight", light)
    e_centre, e_size, pivot, seat_back = _body(b, rng, top, y_b, paint, dark, metal)
    for sx in (1, -1):
        b.part("swingarm", cylinder(pivot + [sx * arm_x, 0, 0], (sx * arm_x, y_b, radius), 0.03, segments=6),
               metal)
    peg_y, peg_z = pivot[1] + rng.uniform(-0.12, 0.0), rng.uniform(0.28, 0.36)
    peg_x = e_size[0] / 2 + rng.uniform(0.05, 0.09)
    for side, sx in SIDES:
        outer = (sx * peg_x, peg_y, peg_z)
        b.part("footrest", cylinder((sx * e_size[0] / 2 * 0.8, peg_y, peg_z), outer, 0.015, segments=6), dark)
        b.keypoint(f"footrest_{side}", outer)
    _exhaust(b, rng, e_centre, e_size, y_b, arm_x + rng.uniform(0.06, 0.1), metal)
    guard = np.linspace(np.pi * 0.35, np.pi * 0.8, 5)  # front mudguard over the tyre's top-front
    _arc(b, "mudguard", y_f, radius, radius + 0.03, guard, front_w + 0.03, 0.012, paint)
    if rng.random() < 0.35:
        _fairing(b, rng, top, light, paint)
    if rng.random() < 0.2:
        bs = (rng.uniform(0.34, 0.42), 0.32, rng.uniform(0.22, 0.3))
        bc = seat_back + [0.0, 0.02, bs[2] / 2 + 0.03]
        b.part("rear_box", box(bc, bs), random_material(rng, "dark", textured=0.2))
        b.part("rack", box(box_corner(bc, bs, 0, 0, -1), (0.3, 0.3, 0.02)), metal)
    return b.build()
