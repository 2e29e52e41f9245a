"""The evaluation of wide-camera records: the node's perspective crop with the record's camera, rotation errors
in the real camera, the affine-crop option, the off-axis table, and the affine crop kept for other records."""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
import pytest

from starmap_ros import StarMap
from starmap_ros.core.boxes import Boxes
from starmap_ros.core.geometry import rotation_error
from starmap_ros.core.keypoint_ids import load_templates, templates_to_json
from starmap_ros.runtime.package_files import resolve_model_path
from starmap_ros.runtime.session import StarMapSession
from test.training.test_train_e2e import make_fake_cache
from training.dataset import load_rgb
from training.eval_objects import EvalConfig, evaluate_records
from training.eval_report import perspective_table_lines
from training.eval_summary import off_axis_summary, summarize
from training.evaluate import PredictorRunner
from training.records import read_records
from training.synthetic.generate import GenerateConfig, generate_dataset


@pytest.fixture(scope="module")
def wide(tmp_path_factory):
    root = tmp_path_factory.mktemp("wide") / "cache"
    config = GenerateConfig(train=0, val=0, test=6, novel=0, size=160, seed=4, template_instances=4,
                            wide_fov_deg=(80.0, 100.0), wide_offset=0.9)
    generate_dataset(root, config, workers=0, chunk=3, progress=False)
    records = read_records(str(root / "test.jsonl"))
    return str(root), records, load_templates(str(root / "templates.json"))


def _runner(templates):
    """The shipped model, its spec carrying the cache's templates so that the facade names keypoints alike."""
    session = StarMapSession(resolve_model_path(""), threads=1)
    templates_json = json.dumps(templates_to_json(templates))
    return PredictorRunner(dataclasses.replace(session.spec, templates_json=templates_json), session.run)


@pytest.fixture(scope="module")
def runner(wide):
    return _runner(wide[2])


def _facade_objects(runner, root, records, with_intrinsics: bool, config=None):
    facade = StarMap.from_runner(runner, config or EvalConfig().decode_config())
    found = []
    for record in records:
        image = load_rgb(os.path.join(root, record.image_path))
        boxes = Boxes(np.array([record.box]), [1.0], (record.category,))
        camera = record.camera_intrinsics() if with_intrinsics else None
        found.append(facade(image, boxes, intrinsics=camera).objects[0])
    return found


def test_wide_records_are_evaluated_through_the_nodes_perspective_crop(wide, runner):
    root, records, templates = wide
    assert all(r.perspective_crop for r in records)
    # the closed-form depth fit: the ground-truth channels below have exact depth and grid-quantised peaks, the
    # opposite of a trained network's errors, for which the refinement down-weights depth
    config = EvalConfig(batch_size=1, depth_weight=1.0)
    figures = evaluate_records(runner, records, root, templates, config, progress=False)
    expected = _facade_objects(runner, root, records, with_intrinsics=True, config=config.decode_config())
    estimates = 0
    for record, figure, found in zip(records, figures, expected):
        assert figure["crop"] == "perspective" and figure["status"] == found.status
        assert figure["off_axis_deg"] > 0.0
        if found.rotation_view is None:
            assert figure["errors"]["predicted/depth"] is None
            continue
        estimates += 1
        assert found.virtual_rotation is not None
        # The figure is measured in the real camera; the same angle in the virtual camera, where the label is.
        assert figure["errors"]["predicted/depth"] == pytest.approx(
            rotation_error(found.rotation_view, record.rotation()), abs=1e-9)
    assert estimates >= 3
    # Ground-truth channels through the perspective crop and R_v^T land on the real-camera ground truth, to
    # within the output grid's quantisation, however far off axis the object is.
    gt_all = [f["errors"]["gt_all/depth"] for f in figures]
    assert all(e is not None for e in gt_all) and np.rad2deg(max(gt_all)) < 8.0
    assert max(f["off_axis_deg"] for f in figures) > 25.0


def test_the_affine_option_cuts_the_affine_crop_and_compares_in_the_real_camera(wide, runner):
    root, records, templates = wide
    config = EvalConfig(batch_size=2, crop="affine")
    figures = evaluate_records(runner, records, root, templates, config, progress=False)
    expected = _facade_objects(runner, root, records, with_intrinsics=False)
    off_axis = np.array([f["off_axis_deg"] for f in figures])
    assert off_axis.max() > 15.0  # off-centre objects in wide cameras
    for record, figure, found in zip(records, figures, expected):
        assert figure["crop"] == "affine" and figure["status"] == found.status
        if found.rotation_view is not None:
            # The affine crop answers in the real camera's view frame: compare with the real camera's label.
            assert figure["errors"]["predicted/depth"] == pytest.approx(
                rotation_error(found.rotation_view, record.camera_rotation()), abs=1e-9)
    # Even ground-truth channels cannot fix the affine crop's perspective: the farthest object is off by a
    # good part of its off-axis angle (the error the perspective crop removes, see the test above).
    farthest = int(np.argmax(off_axis))
    assert np.rad2deg(figures[farthest]["errors"]["gt_all/depth"]) > 0.5 * off_axis[farthest]
    summary = summarize(figures)
    assert summary["crops"] == {"perspective": 0, "affine": len(records)}
    lines = perspective_table_lines(summary, dataclasses.asdict(config))
    assert "Crop mode `affine`: 0 perspective and 6 affine crops" in " ".join(lines)
    assert sum(m["n"] for m in summary["off_axis"].values()) == len(records)


def test_records_without_a_calibrated_camera_keep_the_affine_crop(tmp_path):
    root = make_fake_cache(str(tmp_path), {"test": 3}, size=160)
    records = read_records(os.path.join(root, "test.jsonl"))
    templates = load_templates(os.path.join(root, "templates.json"))
    figures = evaluate_records(_runner(templates), records, root, templates, EvalConfig(), progress=False)
    assert [f["crop"] for f in figures] == ["affine"] * 3
    assert all(f["off_axis_deg"] is None for f in figures)
    summary = summarize(figures)
    assert summary["off_axis"] == {} and perspective_table_lines(summary, {}) == []


def test_off_axis_table_bins_by_angle():
    def figure(angle, error):
        return {"viewpoint_valid": True, "off_axis_deg": angle, "errors": {"k": error}}

    objects = [figure(3.0, 0.1), figure(9.9, None), figure(12.0, 0.2), figure(41.0, 1.0), figure(None, 0.0)]
    table = off_axis_summary(objects, "k")
    assert list(table) == ["0-10", "10-20", "30+"]
    assert table["0-10"]["n"] == 2 and table["0-10"]["n_failed"] == 1
    assert table["10-20"]["acc_pi6"] == 1.0 and table["30+"]["acc_pi6"] == 0.0
    with pytest.raises(ValueError, match="crop must be one of"):
        EvalConfig(crop="perspective")
