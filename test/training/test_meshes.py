"""The real-mesh pipeline on a small mesh the test writes itself: an asymmetric box with a nose on its front,
in an odd file orientation (front along file +x, up along file -z) and offset; no network, no assimp."""

import csv

import numpy as np
import pytest

from starmap_ros.core.symmetry import Symmetry
from training.meshes.contact_sheet import render_view
from training.meshes.convert import convert_single
from training.meshes.keypoints import closest_points_on_triangles, snap_keypoints
from training.meshes.labels import COLUMNS, held_out_ids, parse_row, read_models, rule_splits
from training.meshes.normalise import canonical_rotation, normalise_mesh
from training.meshes.real_instance import real_instance
from training.synthetic.categories import get_category

# Canonical design (before the odd placement): body 2 (x, width) x 1 (y, depth) x 0.5 (z, height), centred at
# the origin, with a nose 0.4 x 0.2 x 0.2 sticking out of its front face (-y) at the left (+x) half.
BODY = (np.array([-1.0, -0.5, -0.25]), np.array([1.0, 0.5, 0.25]))
NOSE = (np.array([0.3, -0.7, -0.1]), np.array([0.7, -0.5, 0.1]))
# File frame of the written OBJ: canonical -y (front) is file +x, canonical +z (up) is file -z, so canonical
# +x is file -y; then everything scaled by 3 and offset.
TO_FILE = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # file = TO_FILE @ canonical
SCALE, OFFSET = 3.0, np.array([5.0, -2.0, 7.0])


def box_obj_lines(lo, hi, first: int) -> list[str]:
    """OBJ v / f lines of an axis-aligned box (quads, outward counter-clockwise), vertex indices from first."""
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = []
    for c in corners:
        p = TO_FILE @ np.asarray(c) * SCALE + OFFSET
        lines.append(f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}")
    lines += ["f " + " ".join(str(first + i) for i in q) for q in quads]
    return lines


@pytest.fixture
def nose_box(tmp_path):
    path = tmp_path / "nose_box.obj"
    lines = ["mtllib nose_box.mtl", "usemtl body", *box_obj_lines(*BODY, 1), "usemtl nose",
             *box_obj_lines(*NOSE, 9)]
    path.write_text("\n".join(lines) + "\n")
    (tmp_path / "nose_box.mtl").write_text("newmtl body\nKd 0.8 0.2 0.2\nnewmtl nose\nKd 0.1 0.1 0.9\n")
    table = tmp_path / "models.csv"
    with open(table, "w", newline="") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        writer.writeheader()
        writer.writerow({"id": "test/nose_box", "source": "test", "path": "nose_box.obj", "object": "",
                         "category": "cabinet", "up": "-z", "front": "+x", "symmetry": "discrete:2",
                         "split": "test", "note": ""})
    return path, table


def test_normalise_puts_box_in_canonical_frame(nose_box):
    path, table = nose_box
    (row,) = read_models(table)
    mesh = convert_single(path)
    assert len(mesh.faces) == 24 and [c for _, c in mesh.materials] == [(0.8, 0.2, 0.2), (0.1, 0.1, 0.9)]
    canonical = normalise_mesh(mesh, row.up, row.front)
    lo, hi = canonical.vertices.min(axis=0), canonical.vertices.max(axis=0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
    # Overall extent in canonical units: width 2, depth 1.2 (body + nose), height 0.5, scaled by 1 / 2.
    np.testing.assert_allclose(hi - lo, [1.0, 0.6, 0.25], atol=1e-9)
    nose_vertices = canonical.vertices[np.unique(canonical.faces[canonical.face_material == 1])]
    assert nose_vertices[:, 1].min() == pytest.approx(lo[1])  # the nose is the front-most part: -y
    assert nose_vertices[:, 0].mean() > 0.1  # on the object's left (+x)
    assert np.linalg.det(canonical_rotation(row.up, row.front)) == pytest.approx(1.0)


def test_symmetry_and_split_rule(nose_box):
    _, table = nose_box
    (row,) = read_models(table)
    assert row.symmetry == Symmetry.discrete(2)
    with pytest.raises(ValueError, match="needs order"):
        parse_row({**{c: "" for c in COLUMNS}, "id": "x", "source": "s", "category": "cabinet", "up": "+z",
                   "front": "-y", "symmetry": "discrete:3", "split": "train"})
    ids = [f"s/{i}" for i in range(25)]
    held = held_out_ids(ids)
    assert len(held) == 3 and held == held_out_ids(reversed(ids))  # ceil(10 %) of 25, independent of order


def test_shipped_table_holds_out_a_tenth_of_each_source():
    rows = read_models()
    splits = rule_splits(rows)
    for source in {r.source for r in rows}:
        mine = [r for r in rows if r.source == source]
        assert sum(splits[r.id] == "test" for r in mine) >= 0.1 * len(mine)


def test_keypoints_snap_to_surface_in_category_order(nose_box):
    path, table = nose_box
    (row,) = read_models(table)
    canonical = normalise_mesh(convert_single(path), row.up, row.front)
    names, points = snap_keypoints(row.category, canonical.vertices, canonical.faces)
    full = get_category("cabinet").keypoint_names
    assert list(names) == [n for n in full if n in names] and len(names) == 8
    # Brute force: no sampled surface point is nearer the anchor than the snapped point, and the snapped point
    # is on a triangle (distance to the densely sampled surface ~ 0).
    rng = np.random.default_rng(0)
    tri = canonical.vertices[canonical.faces]
    uv = rng.random((4000, 2))
    uv = np.where(uv.sum(axis=1, keepdims=True) > 1, 1 - uv, uv)
    samples = (tri[:, 0][:, None] + uv[None, :, :1] * (tri[:, 1] - tri[:, 0])[:, None]
               + uv[None, :, 1:] * (tri[:, 2] - tri[:, 0])[:, None]).reshape(-1, 3)
    top_front_left = points[names.index("top_front_left")]
    np.testing.assert_allclose(top_front_left, [0.5, -0.2, 0.125], atol=1e-9)  # body corner behind the nose
    anchors = np.array([[0.3, 0.1, 0.9], [-2.0, 0.0, 0.0]])
    snapped, _ = closest_points_on_triangles(anchors, tri)
    for anchor, point in zip(anchors, snapped):
        assert np.linalg.norm(samples - anchor, axis=1).min() >= np.linalg.norm(point - anchor) - 1e-9
    np.testing.assert_allclose(snapped[1], [-0.5, 0.0, 0.0], atol=1e-9)


def test_back_keypoint_hidden_from_azimuth_zero(nose_box):
    path, table = nose_box
    (row,) = read_models(table)
    instance = real_instance(row, normalise_mesh(convert_single(path), row.up, row.front))
    image, record = render_view(instance, 0.0, size=160, elevation_deg=0.0)
    visible = dict(zip(record.keypoint_names, record.visible))
    assert visible["top_front_left"] and visible["bottom_front_right"]
    assert not visible["bottom_back_left"] and not visible["bottom_back_right"]
    _, behind = render_view(instance, 180.0, size=160, elevation_deg=0.0)
    assert dict(zip(behind.keypoint_names, behind.visible))["bottom_back_left"]
    assert image.shape == (160, 160, 3) and record.extra["symmetry"] == "discrete:2"
