"""The cached generator: round trip via read_records, determinism across workers, reuse, templates, CLI."""

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from starmap_ros.core.keypoint_ids import load_templates
from training.contact_sheet import contact_sheet
from training.contact_sheet import main as sheet_main
from training.records import SPLITS, read_records
from training.synthetic.categories import CATEGORIES, NOVEL_CATEGORIES, SEEN_CATEGORIES
from training.synthetic.generate import GenerateConfig, generate_dataset, main, render_sample
from training.synthetic.templates import category_template, template_seed

CONFIG = GenerateConfig(train=8, val=2, test=2, novel=3, size=48, seed=3, template_instances=12)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    out = tmp_path_factory.mktemp("synthetic") / "cache"
    generate_dataset(out, CONFIG, workers=0, chunk=4, progress=False)
    return out


def test_cache_round_trips_through_read_records(cache):
    manifest = json.loads((cache / "manifest.json").read_text())
    assert manifest["config"]["size"] == 48 and manifest["config_counts"] == CONFIG.counts()
    for split in SPLITS:
        records = read_records(str(cache / f"{split}.jsonl"))
        assert len(records) == CONFIG.counts()[split]
        for index, record in enumerate(records):
            assert record.split == split and record.image_path == f"images/{split}/{index:06d}.png"
            image = cv2.imread(str(cache / record.image_path))
            assert image is not None and image.shape == (48, 48, 3)
            assert record.image_size == (48, 48) and record.num_keypoints > 0
            allowed = NOVEL_CATEGORIES if split == "novel" else SEEN_CATEGORIES
            assert record.category in allowed
        assert manifest["splits"][split]["samples"] == len(records)
    train = read_records(str(cache / "train.jsonl"))
    assert [r.category for r in train] == [SEEN_CATEGORIES[i % len(SEEN_CATEGORIES)] for i in range(8)]


def test_same_arguments_give_identical_bytes_with_any_workers(cache, tmp_path):
    other = tmp_path / "again"
    generate_dataset(other, CONFIG, workers=2, chunk=3, progress=False)
    files = sorted(p.relative_to(cache) for p in cache.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(other) for p in other.rglob("*") if p.is_file())
    for name in files:
        assert (cache / name).read_bytes() == (other / name).read_bytes(), name


def test_rerun_reuses_and_mismatch_is_a_clear_error(cache):
    stamp = (cache / "train.jsonl").stat().st_mtime_ns
    generate_dataset(cache, CONFIG, workers=0, progress=False)
    assert (cache / "train.jsonl").stat().st_mtime_ns == stamp
    with pytest.raises(ValueError, match="other arguments.*--overwrite"):
        generate_dataset(cache, GenerateConfig(train=9, val=2, test=2, novel=3, size=48, seed=3,
                                               template_instances=12), workers=0, progress=False)


def test_interrupted_and_overwritten_caches_regenerate(tmp_path):
    small = GenerateConfig(train=2, val=0, test=0, novel=1, size=32, seed=1, template_instances=10)
    generate_dataset(tmp_path, small, workers=0, progress=False)
    (tmp_path / "manifest.json").unlink()  # as if the run had been killed before the end
    (tmp_path / "keep.txt").write_text("not ours")
    generate_dataset(tmp_path, small, workers=0, progress=False)
    assert (tmp_path / "manifest.json").exists() and (tmp_path / "keep.txt").exists()
    bigger = GenerateConfig(train=3, val=0, test=0, novel=1, size=32, seed=1, template_instances=10)
    generate_dataset(tmp_path, bigger, workers=0, overwrite=True, progress=False)
    assert len(read_records(str(tmp_path / "train.jsonl"))) == 3


def test_templates_have_every_category_and_its_names(cache):
    templates = load_templates(cache / "templates.json")
    assert set(templates) == set(SEEN_CATEGORIES) | set(NOVEL_CATEGORIES)  # extra categories only on request
    for name, template in templates.items():
        assert template.names == CATEGORIES[name].keypoint_names
        assert np.all(np.abs(template.points) <= 0.5)
    chair = templates["chair"]
    front, back = chair.names.index("seat_front_left"), chair.names.index("back_top_left")
    assert chair.points[back, 1] > chair.points[front, 1] and chair.points[back, 2] > chair.points[front, 2]
    np.testing.assert_allclose(chair.points, category_template("chair", 12, seed=3).points, atol=1e-6)


def test_cli_rejects_bad_arguments(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--train", "-1", "--quiet"]) == 2
    assert "must be >= 0" in capsys.readouterr().err
    assert main(["--out", str(tmp_path), "--size", "8", "--quiet"]) == 2


def test_contact_sheet_draws_the_cache(cache, tmp_path):
    sheet = contact_sheet(cache, n=5, columns=3, tile=96)
    assert sheet.shape == (2 * 96, 3 * 96, 3)
    assert sheet[:96, :96].std() > 5  # a drawn tile, not padding
    assert np.all(sheet[96:, 192:] == 40)  # the sixth slot is empty padding
    out = tmp_path / "sheet.png"
    assert sheet_main(["--cache", str(cache), "--out", str(out), "--n", "4", "--tile", "64"]) == 0
    assert cv2.imread(str(out)).shape == (64, 4 * 64, 3)
    assert sheet_main(["--cache", str(Path(tmp_path) / "missing"), "--out", str(out)]) == 2


def test_plan_only_writes_the_manifest_without_rendering(tmp_path):
    out, plan = tmp_path / "cache", tmp_path / "plan.json"
    args = ["--out", str(out), "--train", "3", "--val", "1", "--test", "2", "--novel", "1", "--size", "64",
            "--seed", "3", "--workers", "0", "--quiet"]
    assert main(args + ["--plan-only", str(plan)]) == 0
    assert not out.exists()
    planned = json.loads(plan.read_text())
    assert main(args) == 0
    made = json.loads((out / "manifest.json").read_text())
    assert planned["planned"] and planned["config"] == made["config"]
    assert planned["config_counts"] == made["config_counts"]
    samples = {k: v["samples"] for k, v in made["splits"].items()}
    assert {k: v["samples"] for k, v in planned["splits"].items()} == samples


def test_template_seeds_of_the_first_categories_did_not_move_when_extra_ones_came():
    # values of the formula over the 14 categories that existed before motorbike and train
    assert [template_seed(0, c, 0) for c in ("aeroplane", "sofa", "tvmonitor")] == \
        [1310935274, 1912861363, 1186086308]


def test_extra_categories_join_train_and_val_only(tmp_path):
    plain = GenerateConfig(train=13, val=2, test=3, novel=1, size=32, seed=2, template_instances=5)
    extra = dataclasses.replace(plain, extra_categories=("motorbike", "train"))
    assert "extra_categories" not in plain.to_json() and extra.to_json()["extra_categories"] == ["motorbike", "train"]
    generate_dataset(tmp_path / "extra", extra, workers=0, progress=False)
    train = read_records(str(tmp_path / "extra" / "train.jsonl"))
    assert [r.category for r in train][11:] == ["motorbike", "train"]
    assert set(load_templates(tmp_path / "extra" / "templates.json")) >= {"motorbike", "train", "chair"}
    test_plain = [render_sample(plain, "test", i)[1] for i in range(3)]
    test_extra = read_records(str(tmp_path / "extra" / "test.jsonl"))
    assert [(r.category, r.instance, r.viewpoint, r.keypoints_2d) for r in test_extra] == \
        [(r.category, r.instance, r.viewpoint, r.keypoints_2d) for r in test_plain]  # the same held-out objects


def test_extra_categories_must_be_known(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--extra-categories", "chair", "--quiet"]) == 2
    assert "--extra-categories chair: each once, from motorbike,train" in capsys.readouterr().err
