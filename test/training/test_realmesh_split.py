"""The generator's real-mesh splits on a tiny mesh table the test builds itself (the nose box of test_meshes,
through the mesh pipeline's own convert / normalise / keypoint / index steps; no network, no assimp), and the
evaluation on them with a tiny ONNX model."""

import csv
import json

import cv2
import numpy as np
import pytest

from starmap_ros.core.geometry import rotation_from_viewpoint
from test.runtime.tiny_model import build_tiny_model
from test.training.test_meshes import BODY, NOSE, box_obj_lines
from training import evaluate, realmesh_summary
from training.meshes.convert import convert_single
from training.meshes.labels import COLUMNS, read_models
from training.meshes.normalise import normalise_mesh
from training.meshes.objfile import write_obj
from training.meshes.pipeline import model_record, write_index
from training.meshes.real_instance import real_instance
from training.realmesh_summary import accuracy_errors
from training.records import read_records
from training.synthetic.generate import GenerateConfig, generate_dataset, render_sample

# id, category, table split, symmetry: two seen test meshes, a seen train mesh, a novel-category train mesh.
MODELS = (("test/box_a", "cabinet", "test", "discrete:2"), ("test/car_b", "car", "test", "none"),
          ("test/box_c", "cabinet", "train", "none"), ("test/shelf_d", "bookshelf", "train", "none"))
VIEWS, SIZE = 3, 96


@pytest.fixture(scope="module")
def mesh_dir(tmp_path_factory):
    """A ``make meshes``-style folder (obj/, models.jsonl) with the four MODELS, all the nose box."""
    root = tmp_path_factory.mktemp("meshes")
    raw = root / "nose_box.obj"
    raw.write_text("\n".join(["mtllib nose_box.mtl", "usemtl body", *box_obj_lines(*BODY, 1), "usemtl nose",
                              *box_obj_lines(*NOSE, 9)]) + "\n")
    (root / "nose_box.mtl").write_text("newmtl body\nKd 0.8 0.2 0.2\nnewmtl nose\nKd 0.1 0.1 0.9\n")
    with open(root / "models.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, COLUMNS)
        writer.writeheader()
        for model_id, category, split, symmetry in MODELS:
            writer.writerow({"id": model_id, "source": "test", "path": raw.name, "object": "", "category": category,
                             "up": "-z", "front": "+x", "symmetry": symmetry, "split": split, "note": ""})
    entries = []
    for row in read_models(root / "models.csv", check_split=False):
        canonical = normalise_mesh(convert_single(raw), row.up, row.front)
        obj_path = root / "obj" / f"{row.id.replace('/', '__')}.obj"
        write_obj(obj_path, canonical)
        entries.append(model_record(row, obj_path, real_instance(row, canonical), len(canonical.faces)))
    write_index(root, entries)
    return root


@pytest.fixture(scope="module")
def real_cache(mesh_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp("realmesh") / "cache"
    config = GenerateConfig(0, 0, 2, 0, SIZE, 7, template_instances=2, real_meshes=str(mesh_dir), real_views=VIEWS)
    manifest = generate_dataset(out, config, workers=0, chunk=2, progress=False)
    return out, manifest


def table(mesh_dir) -> dict[str, dict]:
    return {e["id"]: e for e in map(json.loads, (mesh_dir / "models.jsonl").read_text().splitlines())}


def projected(record) -> np.ndarray:
    """The record's canonical keypoints (K, 3) through its pose and pinhole camera, (K, 2) image px."""
    vp = record.viewpoint
    view = np.asarray(record.keypoints_3d) @ rotation_from_viewpoint(vp.azimuth, vp.elevation, vp.theta).T
    view = view + np.asarray(record.extra["translation"])
    depth = -view[:, 2]
    return np.stack([vp.principal_point[0] + vp.focal * view[:, 0] / depth,
                     vp.principal_point[1] - vp.focal * view[:, 1] / depth], axis=1)


def test_test_split_holds_only_test_meshes_of_seen_categories(real_cache, mesh_dir):
    out, manifest = real_cache
    models = table(mesh_dir)
    records = read_records(str(out / "realmesh.jsonl"))
    assert len(records) == 2 * VIEWS and manifest["config_counts"]["realmesh"] == 2 * VIEWS
    assert [r.extra["model_id"] for r in records] == ["test/box_a"] * VIEWS + ["test/car_b"] * VIEWS
    for index, record in enumerate(records):
        model = models[record.extra["model_id"]]
        assert record.split == "test" and record.extra["mesh_split"] == "test" == model["split"]
        assert record.category == model["category"] and record.extra["mesh_source"] == "test"
        assert record.extra["symmetry"] == model["symmetry"] == record.extra["view_symmetry"]
        assert list(record.keypoint_names) == model["keypoint_names"]
        np.testing.assert_allclose(record.keypoints_3d, model["keypoints"], atol=1e-6)
        assert record.image_path == f"images/realmesh/{index:06d}.png"
        image = cv2.imread(str(out / record.image_path))
        assert image is not None and image.shape == (SIZE, SIZE, 3) and record.extra["visible_pixels"] > 0
    novel = read_records(str(out / "realmesh_novel.jsonl"))
    assert [(r.extra["model_id"], r.split, r.category) for r in novel] == [("test/shelf_d", "novel", "bookshelf")] * 3
    assert manifest["real_models"] == {"realmesh": ["test/box_a", "test/car_b"], "realmesh_novel": ["test/shelf_d"]}
    assert len(read_records(str(out / "test.jsonl"))) == 2  # the procedural test split beside it


def test_keypoints_project_into_the_image_with_visibility(real_cache):
    out, _ = real_cache
    novel = read_records(str(out / "realmesh_novel.jsonl"))
    for record in read_records(str(out / "realmesh.jsonl")) + novel:
        uv, visible = np.asarray(record.keypoints_2d), np.asarray(record.visible)
        np.testing.assert_allclose(uv, projected(record), atol=1e-3)
        inside = (uv >= -0.5).all(axis=1) & (uv < SIZE - 0.5).all(axis=1)
        assert visible.sum() >= 3 and (inside | ~visible).all()  # the visible ones project inside the image
        # A convex box never shows all 8 corners (cabinet), nor its front and back faces at once (the car's
        # front and rear lights): some keypoint is hidden in every view. (A shelf's 6 can all be in sight.)
        assert record in novel or not visible.all()
        x0, y0, x1, y1 = record.box
        assert (uv[visible] >= [x0 - 2, y0 - 2]).all() and (uv[visible] <= [x1 + 2, y1 + 2]).all()


def test_train_option_appends_only_train_meshes_of_seen_categories(mesh_dir, tmp_path):
    config = GenerateConfig(2, 1, 0, 0, 64, 3, template_instances=2, real_meshes=str(mesh_dir), real_split="train",
                            real_views=2, real_val_views=1)
    generate_dataset(tmp_path, config, workers=0, chunk=3, progress=False)
    train, val = read_records(str(tmp_path / "train.jsonl")), read_records(str(tmp_path / "val.jsonl"))
    assert [r.extra.get("model_id") for r in train] == [None, None, "test/box_c", "test/box_c"]
    assert [r.extra.get("model_id") for r in val] == [None, "test/box_c"]
    assert {r.split for r in train} == {"train"} and {r.split for r in val} == {"val"}
    assert train[2].image_path == "images/train/000002.png" and not (tmp_path / "realmesh.jsonl").exists()
    assert train[2].keypoints_2d != train[3].keypoints_2d != val[1].keypoints_2d  # different random views


def test_procedural_samples_and_default_manifest_do_not_change(mesh_dir):
    plain = GenerateConfig(2, 1, 1, 1, 48, 5, template_instances=2)
    real = GenerateConfig(2, 1, 1, 1, 48, 5, template_instances=2, real_meshes=str(mesh_dir))
    assert not any(k.startswith("real") for k in plain.to_json()) and plain.file_counts() == plain.counts()
    assert real.to_json()["real_views"] == 10 and len(real.to_json()["real_models"]) == 12  # the table's digest
    for split, index in (("train", 1), ("test", 0), ("novel", 0)):
        image_a, record_a = render_sample(plain, split, index)
        image_b, record_b = render_sample(real, split, index)
        assert np.array_equal(image_a, image_b) and record_a == record_b


def test_missing_table_names_the_fix(tmp_path):
    with pytest.raises(ValueError, match="make meshes"):
        GenerateConfig(0, 0, 0, 0, real_meshes=str(tmp_path))
    with pytest.raises(ValueError, match="real-split"):
        GenerateConfig(0, 0, 0, 0, real_split="val")


def test_evaluation_reports_the_real_mesh_splits(real_cache, tmp_path):
    out, _ = real_cache
    model = build_tiny_model(tmp_path / "tiny.onnx", 64, 16)
    report = evaluate.main(["--model", str(model), "--data", str(out), "--split", "test", "realmesh",
                            "realmesh_novel", "--out", str(tmp_path / "report"), "--latency-runs", "0",
                            "--no-progress", "--threads", "1"])
    realmesh = report["splits"]["realmesh"]
    assert realmesh["n"] == 2 * VIEWS and realmesh["categories"] == ["cabinet", "car"]
    assert set(realmesh["rotation_sym"]["predicted/depth"]) >= {"cabinet", "car", "overall"}
    assert set(realmesh["pck"]["learned"]) >= {"cabinet", "car"}  # learned ids from the procedural templates
    assert report["splits"]["realmesh_novel"]["categories"] == ["bookshelf"]
    text = (tmp_path / "report" / "report.md").read_text()
    assert "## Split `realmesh`" in text and "## Split `realmesh_novel`" in text


def test_mesh_clustered_standard_error_by_hand():
    # Two meshes of 10 views, accuracies 0.2 and 0.6: pooled 0.4; binomial sqrt(0.4 * 0.6 / 20);
    # clustered sqrt(2 / 1) * sqrt((10 * -0.2)^2 + (10 * 0.2)^2) / 20 = sqrt(2) * sqrt(8) / 20 = 0.2.
    pooled = accuracy_errors(np.array([0.2, 0.6]), np.array([10, 10]))
    assert pooled["acc_pi6"] == pytest.approx(0.4) and pooled["se_meshes"] == pytest.approx(0.2)
    assert pooled["se_objects"] == pytest.approx(np.sqrt(0.012)) and pooled["meshes"] == 2
    assert accuracy_errors(np.array([0.5]), np.array([4]))["se_meshes"] is None


def test_per_mesh_summary_of_an_evaluation(real_cache, tmp_path):
    out, _ = real_cache
    model = build_tiny_model(tmp_path / "tiny.onnx", 64, 16)
    evaluate.main(["--model", str(model), "--data", str(out), "--split", "realmesh", "--out", str(tmp_path / "r"),
                   "--latency-runs", "0", "--no-progress", "--threads", "1"])
    summary = realmesh_summary.main(["--report", str(tmp_path / "r"), "--data", str(out)])
    objects = [json.loads(line) for line in (tmp_path / "r" / "objects.jsonl").read_text().splitlines()]
    for name, field in (("plain", "errors"), ("symmetry-aware", "sym_errors")):
        table = summary["realmesh"][name]
        assert list(table["meshes"]) == ["test/box_a", "test/car_b"] and list(table["pooled"])[-1] == "overall"
        assert [m["n"] for m in table["meshes"].values()] == [VIEWS, VIEWS]
        errors = [np.pi if o[field]["predicted/depth"] is None else o[field]["predicted/depth"] for o in objects]
        assert table["pooled"]["overall"]["acc_pi6"] == pytest.approx(np.mean(np.array(errors) <= np.pi / 6))
    assert "| test/box_a | cabinet | 3 |" in (tmp_path / "r" / "realmesh_meshes.md").read_text()


def test_real_sources_keeps_only_those_sources_and_the_digest_names_the_models(mesh_dir, tmp_path):
    entries = [json.loads(line) for line in (mesh_dir / "models.jsonl").read_text().splitlines()]
    for entry in entries:
        entry["source"] = "other" if entry["id"] == "test/box_c" else "test"
    (tmp_path / "models.jsonl").write_text("".join(json.dumps(e) + "\n" for e in entries))
    (tmp_path / "obj").symlink_to(mesh_dir / "obj")
    every = GenerateConfig(0, 0, 0, 0, real_meshes=str(tmp_path), real_split="train", real_views=2)
    only_test = GenerateConfig(0, 0, 0, 0, real_meshes=str(tmp_path), real_split="train", real_views=2,
                               real_sources=("test",))
    assert [m.id for m in every.real_blocks()["train"][0]] == ["test/box_c"]
    assert only_test.real_blocks()["train"][0] == () and only_test.file_counts()["train"] == 0
    assert "real_sources" not in only_test.to_json()  # the digest, not the filter, identifies the cache
    assert only_test.to_json()["real_models"] != every.to_json()["real_models"]
    with pytest.raises(ValueError, match="real-sources.*make meshes"):
        GenerateConfig(0, 0, 0, 0, real_meshes=str(tmp_path), real_sources=("torcs",))
