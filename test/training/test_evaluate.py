"""The evaluation runs the node's pipeline: same crops, same decode, same rotation as ``StarMap.from_runner``."""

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
from training.eval_objects import (
    EvalConfig,
    decode_variants,
    evaluate_records,
    evaluation_pipeline,
    prepare_record,
)
from training.eval_summary import rotation_summary
from training.evaluate import PredictorRunner
from training.records import read_records


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    root = make_fake_cache(str(tmp_path_factory.mktemp("cache")), {"test": 5}, size=160)
    records = read_records(os.path.join(root, "test.jsonl"))
    return root, records, load_templates(os.path.join(root, "templates.json"))


@pytest.fixture(scope="module")
def runner(cache):
    """The shipped model, its spec carrying the cache's templates so that the facade names keypoints alike."""
    session = StarMapSession(resolve_model_path(""), threads=1)
    templates_json = json.dumps(templates_to_json(cache[2]))
    return PredictorRunner(dataclasses.replace(session.spec, templates_json=templates_json), session.run)


def test_evaluation_and_facade_give_the_same_rotation(cache, runner):
    root, records, templates = cache
    config = EvalConfig(batch_size=1)  # one crop per model call, as the facade makes for one box
    pipeline = evaluation_pipeline(runner, templates, config)
    facade = StarMap.from_runner(runner, config.decode_config())
    objects = evaluate_records(runner, records, root, templates, config, progress=False)
    estimates = 0
    for record, figures in zip(records, objects):
        image = load_rgb(os.path.join(root, record.image_path))
        expected = facade(image, Boxes(np.array([record.box]), [1.0], (record.category,))).objects[0]
        prepared = prepare_record(pipeline, record, root, config)
        found = decode_variants(pipeline, runner.run(prepared.crops.batch), [prepared], config)["predicted/depth"][0]
        assert found.status == expected.status == figures["status"]
        np.testing.assert_array_equal(found.keypoints_xy, expected.keypoints_xy)
        np.testing.assert_array_equal(found.keypoint_ids, expected.keypoint_ids)
        if expected.rotation_view is None:
            assert found.rotation_view is None and figures["errors"]["predicted/depth"] is None
            continue
        estimates += 1
        np.testing.assert_array_equal(found.rotation_view, expected.rotation_view)
        assert figures["errors"]["predicted/depth"] == pytest.approx(
            rotation_error(expected.rotation_view, record.rotation()), abs=1e-12)
    assert estimates >= 3  # the comparison covered real solutions, not only failures


def test_batching_leaves_the_figures_alone(cache, runner):
    root, records, templates = cache
    single = evaluate_records(runner, records, root, templates, EvalConfig(batch_size=1), progress=False)
    batched = evaluate_records(runner, records, root, templates, EvalConfig(batch_size=4), progress=False)
    for a, b in zip(single, batched):
        assert a["status"] == b["status"] and a["pck"] == b["pck"]
        for key, error in a["errors"].items():
            assert (error is None) == (b["errors"][key] is None), key
            if error is not None:
                assert error == pytest.approx(b["errors"][key], abs=1e-4), key


def test_a_box_the_node_rejects_is_a_failure(cache, runner):
    root, records, templates = cache
    tiny = dataclasses.replace(records[0], box=(20.0, 20.0, 22.0, 23.0))  # 3 px: below min_box_size (4 px)
    figures = evaluate_records(runner, [tiny, records[1]], root, templates, EvalConfig(), progress=False)
    rejected = figures[0]
    assert rejected["status"] == "rejected_box:too_small"
    assert all(error is None for error in rejected["errors"].values())
    assert rejected["pck"] == {"learned": [0, 8], "oracle": [0, 8]}
    assert rejected["channels"] == {"gt": [], "pred": []}
    assert figures[1]["status"] != rejected["status"]
    overall = rotation_summary(figures, "predicted/depth")["overall"]
    assert overall["n"] == 2 and overall["n_failed"] >= 1


