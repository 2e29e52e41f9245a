"""python -m training.confidence_data: the evaluation's per-object path -> training.calibrate's .npz."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest

from starmap_ros.core.confidence import FEATURE_NAMES
from starmap_ros.core.keypoint_ids import load_templates
from starmap_ros.runtime.package_files import resolve_model_path
from starmap_ros.runtime.session import StarMapSession
from test.training.test_train_e2e import make_fake_cache
from training.calibrate import load_calibration_data
from training.confidence_data import assign_roles, main
from training.eval_objects import EvalConfig, evaluate_records
from training.evaluate import PredictorRunner
from training.records import read_records, write_records


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    root = make_fake_cache(str(tmp_path_factory.mktemp("cache")), {"val": 6, "test": 4}, size=160)
    out = tmp_path_factory.mktemp("out") / "features.npz"
    model = str(resolve_model_path(""))
    assert main(["--model", model, "--data", root, "--split", "val", "test", "novel", "--out", str(out),
                 "--threads", "1", "--batch-size", "4"]) == 0
    with np.load(out, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    return root, model, out, arrays


def test_rows_match_the_evaluation_and_roles_follow_the_splits(written):
    root, model, _, arrays = written
    assert arrays["features"].shape == (10, len(FEATURE_NAMES)) and tuple(arrays["feature_names"]) == FEATURE_NAMES
    assert list(arrays["group"]) == ["val"] * 6 + ["test"] * 4  # the novel split file is absent: skipped
    assert set(arrays["split"][:6]) <= {"train", "calib"} and set(arrays["split"][6:]) == {"test"}
    session = StarMapSession(model, threads=1)
    records = read_records(os.path.join(root, "val.jsonl")) + read_records(os.path.join(root, "test.jsonl"))
    figures = evaluate_records(PredictorRunner(session.spec, session.run), records, root,
                               load_templates(os.path.join(root, "templates.json")), EvalConfig(), progress=False)
    expected = np.array([np.nan if f["sym_errors"]["predicted/depth"] is None else f["sym_errors"]["predicted/depth"]
                         for f in figures])
    np.testing.assert_allclose(arrays["errors"], expected, atol=1e-9, equal_nan=True)
    estimated = np.isfinite(arrays["errors"])
    assert estimated.sum() >= 3
    # the error vector's length is the geodesic angle; its features exist exactly where an estimate does
    np.testing.assert_allclose(np.linalg.norm(arrays["error_vectors"][estimated], axis=1), arrays["errors"][estimated],
                               atol=1e-6)
    assert np.all(np.isfinite(arrays["features"][estimated])) and np.all(np.isnan(arrays["features"][~estimated]))


def test_the_file_loads_in_calibrate(written):
    data = load_calibration_data(written[2])
    assert len(data.errors) + data.dropped == 10 and data.error_vectors.shape == (len(data.errors), 3)
    assert set(data.group) <= {"val", "test"}


def test_assign_roles_is_seeded_and_keeps_other_splits_for_testing():
    groups = np.array(["val"] * 1000 + ["novel"] * 10)
    roles = assign_roles(groups, ["val"], 0.3, seed=4)
    np.testing.assert_array_equal(roles, assign_roles(groups, ["val"], 0.3, seed=4))
    assert set(roles[1000:]) == {"test"} and 0.25 < np.mean(roles[:1000] == "calib") < 0.35


def test_fit_data_folders_fit_every_split_and_the_rest_stay_held_out():
    groups = np.array(["val", "novel", "val", "novel", "test"])
    sources = np.array(["fit", "fit", "held", "held", "held"])
    roles = assign_roles(groups, ["val"], 0.0, seed=0, sources=sources, fit_sources=["fit"])
    np.testing.assert_array_equal(roles, ["train", "train", "train", "test", "test"])


def test_symmetric_views_are_scored_by_the_symmetry_aware_error(tmp_path):
    """The fake box (8 corners of a cuboid) is 2-fold symmetric about z: declared so, its errors are the
    evaluation's symmetry-aware ones, the plain ones are kept beside them, and --error plain restores them."""
    root = make_fake_cache(str(tmp_path / "cache"), {"val": 6}, size=160, seed=2)
    path = os.path.join(root, "val.jsonl")
    records = [dataclasses.replace(r, extra={**r.extra, "view_symmetry": "discrete:2"}) for r in read_records(path)]
    write_records(path, records)
    model = str(resolve_model_path(""))
    arrays = {}
    for kind in ("symmetry", "plain"):
        out = tmp_path / f"{kind}.npz"
        assert main(["--model", model, "--data", root, "--split", "val", "--out", str(out), "--threads", "1",
                     "--error", kind]) == 0
        with np.load(out, allow_pickle=False) as npz:
            arrays[kind] = {k: npz[k] for k in npz.files}
    session = StarMapSession(model, threads=1)
    figures = evaluate_records(PredictorRunner(session.spec, session.run), records, root,
                               load_templates(os.path.join(root, "templates.json")), EvalConfig(), progress=False)
    sym = np.array([np.nan if f["sym_errors"]["predicted/depth"] is None else f["sym_errors"]["predicted/depth"]
                    for f in figures])
    aware, plain = arrays["symmetry"], arrays["plain"]
    assert str(aware["error_kind"]) == "symmetry" and str(plain["error_kind"]) == "plain"
    np.testing.assert_allclose(aware["errors"], sym, atol=1e-9, equal_nan=True)
    np.testing.assert_allclose(plain["errors"], aware["plain_errors"], atol=1e-9, equal_nan=True)
    estimated = np.isfinite(aware["errors"])
    assert estimated.sum() >= 3 and np.all(aware["errors"][estimated] <= plain["errors"][estimated] + 1e-9)
    np.testing.assert_allclose(np.linalg.norm(aware["error_vectors"][estimated], axis=1), aware["errors"][estimated],
                               atol=1e-6)
    assert load_calibration_data(tmp_path / "symmetry.npz").error_kind == "symmetry"
