"""The source allow-list against the reviewed table, and helper-node dropping on a tiny assimp JSON scene the
test writes itself (an aeroplane in FlightGear's file frame: nose -x, +y up, span along z); no download, no
assimp."""

import fnmatch

import numpy as np
import pytest

from training.meshes.convert import scene_mesh
from training.meshes.keypoints import category_anchors
from training.meshes.labels import read_models
from training.meshes.normalise import normalise_mesh
from training.meshes.sources import PROPELLER_HELPERS, SCENERY_HELPERS, SOURCES

EYE = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]


def box(lo, hi) -> tuple[list[float], list[list[int]]]:
    """Flat vertex list and quad faces of an axis-aligned box."""
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    return [c for p in corners for c in p], quads


def node(name: str, mesh: int, offset=(0.0, 0.0, 0.0), children=()) -> dict:
    transform = list(EYE)
    transform[3], transform[7], transform[11] = offset  # row-major 4 x 4: translation in the last column
    return {"name": name, "transformation": transform, "meshes": [mesh], "children": list(children)}


@pytest.fixture
def plane_scene() -> dict:
    """Fuselage 10 long (x, nose at -x), wing 12 span (z), fin up (+y); a 3 x 3 propeller disc 2 ahead of
    the nose, and a "Doublure" (canopy lining) that must stay."""
    parts = [
        box((-5, -0.5, -0.5), (5, 0.5, 0.5)),
        box((-1, -0.1, -6), (1, 0.1, 6)),
        box((0, 0, -0.1), (1, 2, 0.1)),
        box((0, -1.5, -1.5), (0.05, 1.5, 1.5)),
        box((-3, 0.5, -0.3), (-2, 0.8, 0.3)),
    ]
    meshes = [{"vertices": v, "faces": f, "materialindex": i % 2} for i, (v, f) in enumerate(parts)]
    materials = [
        {"properties": [{"key": "$clr.diffuse", "value": [0.9, 0.1, 0.1]}]},
        {"properties": [{"key": "$clr.diffuse", "value": [0.1, 0.1, 0.9]}]},
    ]
    disc = node("Prop_Blur_L", 3, offset=(-7.05, 0.0, 0.0))
    root = {
        "name": "plane.ac",
        "transformation": EYE,
        "children": [
            node("fuselage", 0, children=[disc, node("ARCanopy-Doublure", 4)]),
            node("wing", 1),
            node("fin", 2, offset=(4.0, 0.5, 0.0)),
        ],
    }
    return {"rootnode": root, "meshes": meshes, "materials": materials}


def test_propeller_helpers_drop_discs_not_blades_or_linings():
    helpers = [
        "propblur",
        "Prop_Blur_L",
        "DH4_Blur",
        "left-blur",
        "propdisc",
        "left_propdisk",
        "PropellerDisk",
        "Propeller.Fast",
        "LHFastprop",
        "propblurD",
    ]
    kept = ["Prop_L", "DH4_PropL", "Propeller", "Lblade", "ARCanopy-Doublure", "fuselage", "left_fan_disk"]

    def dropped(name):
        return any(fnmatch.fnmatchcase(name.lower(), p) for p in PROPELLER_HELPERS)

    assert all(dropped(n) for n in helpers)
    assert not any(dropped(n) for n in kept)


def test_scenery_helpers_drop_far_lods_and_wakes_not_ship_groups():
    def dropped(name):
        return any(fnmatch.fnmatchcase(name.lower(), p) for p in SCENERY_HELPERS)

    assert dropped("LOD 1000.000000/4000.000000") and dropped("LOD 1500.000000/2500.000000") and dropped("Wake")
    # The near LOD holds the model; "dad_GROUND" is the parent group of a whole ferry, not a ground plane.
    assert not any(dropped(n) for n in ("LOD 0.000000/1000.000000", "Default LOD", "dad_GROUND", "WakeBoard"))


def test_scene_mesh_drops_helpers_and_keeps_the_nose_at_the_front(plane_scene):
    full = scene_mesh(plane_scene)
    mesh = scene_mesh(plane_scene, PROPELLER_HELPERS)
    assert len(full.faces) == 5 * 12 and len(mesh.faces) == 4 * 12  # the disc's 6 quads, fan-triangulated
    lo, hi = mesh.used_vertices().min(axis=0), mesh.used_vertices().max(axis=0)
    np.testing.assert_allclose([lo, hi], [[-5, -0.5, -6], [5, 2.5, 6]])  # fin moved by its node offset
    assert full.used_vertices()[:, 0].min() == pytest.approx(-7.05)  # the disc would have widened the box
    assert [c for _, c in mesh.materials] == [(0.9, 0.1, 0.1), (0.1, 0.1, 0.9)]
    canonical = normalise_mesh(mesh, "+y", "-x")  # the flightgear_ai rows' labels
    vertices = canonical.used_vertices()
    nose = vertices[vertices[:, 1] < -10 / 24 + 1e-9]
    assert len(nose) and vertices[:, 1].min() == pytest.approx(-10 / 24)  # nose: the front (-y); span 12 largest
    assert np.abs(nose[:, 0]).max() == pytest.approx(0.5 / 12)  # only the fuselage reaches it, on the midline
    assert vertices[:, 2].max() == pytest.approx((2.5 - 1.0) / 12)  # the fin points up (+z)
    wing_tips = vertices[np.abs(vertices[:, 0]) > 0.5 - 1e-9]
    assert np.abs(wing_tips[:, 1]).max() <= 1 / 12 + 1e-9  # span along canonical x (file z)
    np.testing.assert_allclose(np.ptp(vertices, axis=0), [1.0, 10 / 12, 3 / 12], atol=1e-9)


def test_scene_mesh_with_nothing_left_names_the_patterns(plane_scene):
    with pytest.raises(ValueError, match="no mesh left"):
        scene_mesh(plane_scene, ("*",))


def test_table_rows_are_extracted_by_their_source_and_nothing_more():
    rows = read_models()
    assert {r.source for r in rows} <= set(SOURCES)
    for row in rows:
        source = SOURCES[row.source]
        member = "./" + row.path
        assert any(fnmatch.fnmatchcase(member, p) for p in source.members), f"{row.id}: not among members"
        assert not any(fnmatch.fnmatchcase(member, e) for e in source.exclude), f"{row.id}: excluded"
    # The FlightGear and CRRCSim sources list their files one by one: each is used by a row, so only what the
    # table needs is extracted from the packages (287 MB and 1.34 GB; CRRCSim's scenery props stay out).
    for name in ("flightgear_ai", "flightgear_base", "crrcsim"):
        used = {"./" + r.path for r in rows if r.source == name}
        assert set(SOURCES[name].members) == used and len(used) >= 19


def test_every_table_category_has_anchors_inside_the_box():
    for category in {r.category for r in read_models()}:
        names, fractions = category_anchors(category)
        assert len(names) >= 6 and fractions.shape == (len(names), 3) and np.abs(fractions).max() <= 1.0


def test_flightgear_rows_are_distinct_aeroplanes_in_one_frame_with_a_tenth_held_out():
    rows = [r for r in read_models() if r.source == "flightgear_ai"]
    assert {(r.category, r.up, r.front, r.symmetry.to_text()) for r in rows} == {("aeroplane", "+y", "-x", "none")}
    assert len({r.path.split("/")[6] for r in rows}) == len(rows)  # one file (livery) per aircraft type folder
    assert sum(r.split == "test" for r in rows) >= 0.1 * len(rows)


def test_crrcsim_rows_are_distinct_model_aircraft_in_one_frame_with_a_tenth_held_out():
    rows = [r for r in read_models() if r.source == "crrcsim"]
    assert {(r.category, r.up, r.front, r.symmetry.to_text()) for r in rows} == {("aeroplane", "+y", "+z", "none")}
    assert len({r.path for r in rows}) == len(rows) >= 19
    assert not any(n in r.path for r in rows for n in ("copter", "heli", "zagi", "_raven", "_26.ac"))
    assert sum(r.split == "test" for r in rows) >= 0.1 * len(rows)
