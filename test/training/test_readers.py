"""Pascal3D+ / ObjectNet3D readers on fixture releases written in the official layout."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
import scipy.io

from starmap_ros.core.geometry import rotation_from_viewpoint
from test.training import pascal_fixtures as fx
from training.readers import (
    PASCAL3D_CATEGORIES,
    PASCAL3D_KEYPOINTS,
    PascalCamera,
    load_cad_models,
    mesh_visibility,
    read_objectnet3d,
    read_pascal3d,
    starmap_split,
)
from training.readers.mat_utils import load_mat
from training.records import SampleRecord


@pytest.fixture(scope="module")
def pascal(tmp_path_factory):
    root = tmp_path_factory.mktemp("pascal3d")
    expected = fx.write_pascal3d_fixture(root)
    skipped = Counter()
    records = read_pascal3d(root, categories=("car", "chair"), skipped=skipped)
    return root, expected, records, skipped


@pytest.fixture(scope="module")
def objectnet(tmp_path_factory):
    root = tmp_path_factory.mktemp("objectnet3d")
    expected = fx.write_objectnet3d_fixture(root)
    skipped = Counter()
    return root, expected, read_objectnet3d(root, skipped=skipped), skipped


def _key(record: SampleRecord):
    return record.extra["annotation"], record.extra["object_index"]


def _by_key(records):
    return {_key(r): r for r in records}


def test_twelve_categories_with_their_keypoints():
    assert len(PASCAL3D_CATEGORIES) == 12
    assert sum(len(v) for v in PASCAL3D_KEYPOINTS.values()) == 124
    assert all(len(set(v)) == len(v) for v in PASCAL3D_KEYPOINTS.values())


def test_projection_matches_release_transcription():
    rng = np.random.default_rng(0)
    points = rng.uniform(-1, 1, size=(20, 3))
    for _ in range(20):
        a, e, th = rng.uniform(0, 360), rng.uniform(-20, 80), rng.uniform(-40, 40)
        d, f, m, px, py = rng.uniform(4, 30), rng.uniform(0.5, 2), rng.uniform(500, 3000), *rng.uniform(50, 400, 2)
        camera = PascalCamera.from_release(a, e, th, d, f, m, px, py)
        uv, _ = camera.project(points)
        np.testing.assert_allclose(uv + 1.0, fx.matlab_project_3d(points, a, e, th, d, f, m, px, py), atol=1e-8)
        # The release's matrices (Rx(-(pi/2 - e)) Rz(-a), then the 2-D turn by theta) are the core's rotation.
        ar, er, tr = np.deg2rad([a, e, th])
        rz = np.array([[np.cos(-ar), -np.sin(-ar), 0], [np.sin(-ar), np.cos(-ar), 0], [0, 0, 1]])
        ex = -(np.pi / 2 - er)
        rx = np.array([[1, 0, 0], [0, np.cos(ex), -np.sin(ex)], [0, np.sin(ex), np.cos(ex)]])
        r_theta = np.array([[np.cos(tr), -np.sin(tr), 0], [np.sin(tr), np.cos(tr), 0], [0, 0, 1]])
        np.testing.assert_allclose(r_theta @ rx @ rz, rotation_from_viewpoint(ar, er, tr), atol=1e-12)
        np.testing.assert_allclose(camera.to_view(camera.camera_center()[None]), 0.0, atol=1e-9)


def test_relative_depth_sign_is_toward_camera():
    camera = PascalCamera.from_release(0.0, 0.0, 0.0, 10.0, 1.0, 1000.0, 100.0, 100.0)
    # Azimuth 0 puts the camera on -y: a point at -y is nearer, so its depth is positive.
    depth = camera.relative_depth_px(np.array([[0.0, -1.0, 0.0], [0.0, 1.0, 0.0]]), np.zeros(3))
    assert depth[0] > 0 > depth[1]
    # forward distances 9 and 11 against the centre's 10: (10 - z) * 1000 / 10.
    np.testing.assert_allclose(depth, [100.0, -100.0], rtol=1e-9)


def test_mesh_visibility_matches_box_faces():
    rng = np.random.default_rng(1)
    box = fx.BoxModel((1.0, 2.0, 0.8), (0.1, -0.2, 0.4), PASCAL3D_KEYPOINTS["car"])
    kp = box.keypoints()
    points = np.array([kp[n] for n in box.names])
    hidden_seen = 0
    for _ in range(30):
        a, e = rng.uniform(0, 360), rng.uniform(-30, 80)
        centre = fx._camera_center(a, e, 15.0)
        truth = box.visible(centre)
        got = mesh_visibility(box.corners(), box.faces(), points, centre)
        assert got.tolist() == [truth[n] for n in box.names], (a, e)
        hidden_seen += int((~got).sum())
    assert hidden_seen > 30  # the check exercised hidden keypoints, not only visible ones


def test_pascal3d_round_trip(pascal):
    _, expected, records, _ = pascal
    got = _by_key(records)
    assert set(got) == set(expected)
    for key, exp in expected.items():
        rec = got[key]
        arrays = rec.arrays()
        assert rec.category == exp.category and rec.split == exp.split and rec.source == "pascal3d", key
        assert list(rec.keypoint_names) == exp.names, key
        np.testing.assert_allclose(rec.box, exp.bbox, atol=1e-9)
        np.testing.assert_allclose(arrays["xy"], exp.xy, atol=1e-6)
        assert arrays["visible"].tolist() == exp.visible.tolist(), key
        np.testing.assert_allclose(arrays["depth_px"], exp.depth_px, atol=1e-6)
        np.testing.assert_allclose(arrays["canonical"], exp.canonical, atol=1e-12)
        assert rec.extra["viewpoint_annotated"] == exp.viewpoint_annotated
        assert rec.extra["visibility"] == exp.visibility
        assert rec.image_size == fx.IMAGE_SIZE
        if exp.viewpoint_annotated:
            np.testing.assert_allclose(np.rad2deg([rec.viewpoint.azimuth, rec.viewpoint.elevation,
                                                   rec.viewpoint.theta]), exp.viewpoint_deg, atol=1e-9)
            assert rec.viewpoint.focal == pytest.approx(fx.FOCAL * fx.VIEWPORT)
        assert SampleRecord.from_json(rec.to_json()) == rec


def test_projected_cad_keypoints_land_on_annotations(pascal):
    root, _, records, _ = pascal
    checked = 0
    for rec in records:
        if not rec.extra["viewpoint_annotated"]:
            continue
        model = load_cad_models(root / "CAD" / f"{rec.category}.mat", rec.category)[rec.extra["cad_index"] - 1]
        vp = rec.viewpoint
        camera = PascalCamera(vp.azimuth, vp.elevation, vp.theta, rec.extra["distance_cad"], vp.focal,
                              vp.principal_point)
        uv, _ = camera.project(np.array([model.keypoints[n] for n in rec.keypoint_names]))
        visible = np.asarray(rec.visible)
        np.testing.assert_allclose(uv[visible], np.asarray(rec.keypoints_2d)[visible], atol=1e-6)
        # The intrinsics reproduce the same pixels from the view frame (optical frame: y, z flipped).
        view = camera.to_view(np.array([model.keypoints[n] for n in rec.keypoint_names]))
        optical = view * np.array([1.0, -1.0, -1.0])
        pix = optical @ np.asarray(rec.intrinsics).T
        np.testing.assert_allclose(pix[:, :2] / pix[:, 2:], uv, atol=1e-6)
        checked += int(visible.sum())
    assert checked > 40


def test_canonical_frame_is_centred_with_unit_largest_side(pascal):
    for rec in pascal[2]:
        pts = np.asarray(rec.keypoints_3d)
        if rec.num_keypoints >= 8 and "left_back_trunk" in rec.keypoint_names:
            extent = pts.max(axis=0) - pts.min(axis=0)
            assert extent.max() == pytest.approx(1.0)
            np.testing.assert_allclose((pts.max(axis=0) + pts.min(axis=0)) / 2, 0.0, atol=1e-12)
        assert np.all(np.abs(pts) <= 0.5 + 1e-12)


def test_awkward_cases(pascal):
    _, _, records, skipped = pascal
    got = _by_key(records)
    # Unannotated viewpoint (distance 0): coarse angles, only the visible keypoints, no depth.
    unannotated = got[("Annotations/car_imagenet/n02958343_0003.mat", 0)]
    assert not unannotated.extra["viewpoint_annotated"] and all(unannotated.visible)
    assert np.rad2deg(unannotated.viewpoint.azimuth) == pytest.approx(300.0)
    assert not any(unannotated.keypoint_depth_px) and unannotated.intrinsics[0][0] == 0.0
    # Missing viewpoint struct: kept for its keypoints, zero angles.
    absent = got[("Annotations/car_imagenet/n02958343_0003.mat", 1)]
    assert not absent.extra["viewpoint_annotated"] and absent.viewpoint.azimuth == 0.0
    # CAD model 2 of car has no 3-D left_back_trunk: the keypoint is dropped.
    cad2 = got[("Annotations/car_imagenet/n02958343_0002.mat", 0)]
    assert cad2.instance == "car_cad02" and "left_back_trunk" not in cad2.keypoint_names
    # status 3 (occluded by another object) with a location counts as not visible.
    assert cad2.num_keypoints - sum(cad2.visible) > 0
    # Empty anchors: projected keypoints with mesh visibility, some hidden.
    mesh = got[("Annotations/car_imagenet/n02958343_0002.mat", 1)]
    assert mesh.extra["visibility"] == "mesh" and 0 < sum(mesh.visible) < mesh.num_keypoints
    # A VOC image under two categories yields each object once, under its own class.
    assert got[("Annotations/car_pascal/2008_000001.mat", 0)].category == "car"
    assert got[("Annotations/chair_pascal/2008_000001.mat", 1)].category == "chair"
    assert ("Annotations/car_pascal/2008_000001.mat", 1) not in got
    assert skipped == Counter(other_class=4, voc_val_hard=3, not_in_image_sets=1)


def test_starmap_splits(pascal):
    root, _, records, _ = pascal
    test = [r for r in records if r.split == "test"]
    assert {r.extra["subset"] for r in test} == {"pascal"} and {r.extra["list"] for r in test} == {"val"}
    assert not any(r.truncated or r.occluded or r.difficult for r in test)
    assert {r.split for r in records} == {"train", "test"}
    assert starmap_split("imagenet", "val", True, True, True) == "train"
    assert starmap_split("pascal", "train", True, False, False) == "train"
    assert starmap_split("pascal", "val", False, True, False) is None
    only_test = read_pascal3d(root, categories=("car", "chair"), splits=("test",))
    assert sorted(map(_key, only_test)) == sorted(map(_key, test))
    with_val = read_pascal3d(root, categories=("car",), imagenet_val_split="val")
    assert {_key(r)[0] for r in with_val if r.split == "val"} == {"Annotations/car_imagenet/n02958343_0003.mat"}


def test_single_object_file_is_a_bare_struct(pascal):
    root = pascal[0]
    record = load_mat(root / "Annotations/car_imagenet/n02958343_0001.mat")["record"]
    assert not isinstance(record.objects, np.ndarray)  # the awkward case the reader must handle
    assert len([r for r in pascal[2] if "n02958343_0001" in r.image_path]) == 1


def test_bad_inputs_raise_clear_errors(pascal, tmp_path):
    root = pascal[0]
    with pytest.raises(ValueError, match="unknown Pascal3D"):
        read_pascal3d(root, categories=("cat",))
    with pytest.raises(FileNotFoundError, match="image set lists"):
        read_pascal3d(tmp_path, categories=("car",))
    with pytest.raises(ValueError, match="imagenet_val_split"):
        read_pascal3d(root, imagenet_val_split="test")
    bad = tmp_path / "bad.mat"
    bad.write_bytes(b"not a mat file at all")
    with pytest.raises(ValueError, match="not a readable MATLAB"):
        load_mat(bad)
    cad = tmp_path / "car.mat"
    scipy.io.savemat(str(cad), {"car": {"vertices": np.eye(3), "faces": np.array([[1.0, 2.0, 7.0]])}})
    with pytest.raises(ValueError, match="1-based vertex numbers"):
        load_cad_models(cad, "car")


def test_objectnet3d_round_trip(objectnet):
    _, expected, records, skipped = objectnet
    got = _by_key(records)
    assert set(got) == set(expected)
    assert skipped == Counter(no_annotation=1)
    for key, exp in expected.items():
        rec = got[key]
        assert rec.source == "objectnet3d" and rec.split == exp.split and rec.category == exp.category
        assert list(rec.keypoint_names) == exp.names and rec.extra["visibility"] == exp.visibility
        np.testing.assert_allclose(rec.arrays()["xy"], exp.xy, atol=1e-6)
        assert rec.arrays()["visible"].tolist() == exp.visible.tolist()
        np.testing.assert_allclose(rec.arrays()["depth_px"], exp.depth_px, atol=1e-6)
    assert {r.category for r in read_objectnet3d(objectnet[0], categories=("kettle",))} == {"kettle"}
    with pytest.raises(ValueError, match="unknown ObjectNet3D splits"):
        read_objectnet3d(objectnet[0], splits=("trainval",))


def test_cad_index_out_of_range_names_the_file(pascal, tmp_path):
    import shutil

    root = tmp_path / "release"
    shutil.copytree(pascal[0], root)
    # Only model 1 (written as a bare struct, not an array): objects with cad_index 2 now point nowhere.
    fx._write_cads(root / "CAD" / "car.mat", "car", fx.PASCAL_MODELS["car"][:1])
    with pytest.raises(ValueError, match=r"n02958343_0002\.mat, object 1: cad_index 2 out of range 1\.\.1"):
        read_pascal3d(root, categories=("car",))


def test_converter_cli_writes_records(pascal, tmp_path, capsys):
    from training.readers.__main__ import main
    from training.records import read_records

    out = tmp_path / "out" / "pascal.jsonl"
    assert main(["pascal3d", str(pascal[0]), "--out", str(out), "--categories", "car", "chair"]) == 0
    assert sorted(map(_key, read_records(str(out)))) == sorted(map(_key, pascal[2]))
    assert "wrote 10 records" in capsys.readouterr().out
    assert main(["pascal3d", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
