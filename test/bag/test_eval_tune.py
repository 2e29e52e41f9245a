"""`starmap-bag eval` and `tune`: metrics match a direct computation, unmatched ground truth is reported,
a sweep re-decodes cached outputs to the same numbers as a full run, and the tuned YAML is ready to use."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from starmap_ros.bag import evaluate as ev
from starmap_ros.bag.cli import main as cli_main
from starmap_ros.bag.params import format_value, load_settings, tuned_yaml_text
from starmap_ros.bag.run import RunOptions, run_bag
from starmap_ros.bag.tune import parse_param, tune_bag
from starmap_ros.core import metrics
from starmap_ros.core.geometry import matrix_from_quaternion, rotation_error
from test.bag.bag_factory import make_scenes, tiny_model, write_bag

CONFIG = """# a comment that must survive
/**/starmap_node:
  ros__parameters:
    model_path: ""              # model
    peak_threshold: 0.05        # starmap value
    min_keypoints: 3
    class_names: ""
"""


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaltune")
    model = tiny_model(root)
    scenes = make_scenes(6, seed=11)
    bag = write_bag(root / "bag", scenes)
    params = root / "starmap.yaml"
    params.write_text(CONFIG)
    run_bag(bag, root / "run", params, RunOptions(model=str(model), progress=False))
    return root, model, scenes, bag, params


def test_eval_matches_a_direct_computation(data, tmp_path):
    root, model, scenes, bag, params = data
    assert cli_main(["eval", str(root / "run"), "--gt", str(bag), "--report", str(tmp_path / "rep")]) == 0
    result = json.loads((tmp_path / "rep" / "eval.json").read_text())
    records = [json.loads(x) for x in (root / "run" / "results.jsonl").read_text().splitlines()]
    errors = []
    for r in records:
        scene = next(s for s in scenes if s.stamp_ns == r["stamp_ns"])
        gt = matrix_from_quaternion(scene.quaternions[r["detection_index"]])
        predicted = r["rotation_optical"]
        errors.append(np.nan if predicted is None else rotation_error(np.array(predicted), gt))
    want = metrics.rotation_metrics(np.array(errors))
    got = result["categories"]["box"]
    assert got["n"] == len(records) == 12
    assert got["med_err_deg"] == pytest.approx(want["med_err_deg"], abs=1e-9)
    assert got["acc_pi6"] == pytest.approx(want["acc_pi6"])
    assert 0.0 <= got["pck_oracle"] <= 1.0 and got["pck_total"] > 0
    assert result["unmatched"]["ground_truth_without_prediction"] == 0
    for name in ("eval.md", "error_histogram.png", "per_category.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 0
    assert "| box | 12 |" in (tmp_path / "rep" / "eval.md").read_text()
    # One category: its mean over categories is that category's figure.
    assert result["mean"]["acc_pi6"] == got["acc_pi6"] and result["mean"]["med_err_deg"] == got["med_err_deg"]
    table = [line for line in (tmp_path / "rep" / "eval.md").read_text().splitlines() if line.startswith("| ")]
    assert table[1] == "| --- " * 12 + "|" and {line.count("|") for line in table} == {13}
    assert table[-1].startswith("| **mean of categories** |")


def test_unmatched_ground_truth_counts_as_failures(data, tmp_path):
    root, model, scenes, bag, params = data
    predictions, summary = ev.load_predictions(root / "run")
    ground_truth, used = ev.load_ground_truth(bag)
    assert used == {"pose_topic": "/gt/poses", "keypoints_topic": "/gt/keypoints",
                    "detections_topic": "/detections"}
    dropped = {k: v for k, v in predictions.items() if k[0] != scenes[0].stamp_ns}
    full, partial = ev.evaluate(predictions, ground_truth), ev.evaluate(dropped, ground_truth)
    assert partial["unmatched"]["ground_truth_without_prediction"] == 2
    assert partial["all"]["n"] == full["all"]["n"] == 12
    assert partial["all"]["n_failed"] == full["all"]["n_failed"] + sum(
        predictions[(scenes[0].stamp_ns, i)].rotation is not None for i in range(2))


def test_parse_param_ranges_and_lists():
    assert parse_param("peak_threshold=0.1:0.3:0.1") == ("peak_threshold", [0.1, 0.2, 0.3])
    assert parse_param("min_keypoints=3:6:1") == ("min_keypoints", [3, 4, 5, 6])
    assert parse_param("keypoint_id_max_distance=0,0.2") == ("keypoint_id_max_distance", [0.0, 0.2])
    for bad in ("crop_scale=1:2:0.5", "peak_threshold", "min_keypoints=3.5,4", "peak_threshold=0.5:0.1:0.1"):
        with pytest.raises(ValueError, match="--param"):
            parse_param(bad)


def test_tuned_yaml_keeps_the_file_and_types():
    text = tuned_yaml_text(CONFIG, {"peak_threshold": 0.2, "min_keypoints": 4, "max_peaks": 0})
    assert "# a comment that must survive" in text and "# starmap value" in text
    values = yaml.safe_load(text)["/**/starmap_node"]["ros__parameters"]
    assert values["peak_threshold"] == 0.2 and values["min_keypoints"] == 4 and values["max_peaks"] == 0
    assert format_value("peak_threshold", 1) == "1.0" and format_value("class_names", 'a"b') == '"a\\"b"'


def test_sweep_reproduces_the_run_and_writes_a_usable_yaml(data, tmp_path):
    root, model, scenes, bag, params = data
    cache = tmp_path / "outputs.npz"
    options = RunOptions(model=str(model), progress=False)
    result = tune_bag(bag, bag, ["peak_threshold=0.05:0.45:0.1"], "acc_pi6", tmp_path / "tune", params,
                      options, cache=cache)
    rows = {r["values"]["peak_threshold"]: r["metrics"] for r in result["rows"]}
    predictions, _ = ev.load_predictions(root / "run")
    run_metrics = ev.evaluate(predictions, ev.load_ground_truth(bag)[0])["all"]
    assert rows[0.05]["med_err_deg"] == pytest.approx(run_metrics["med_err_deg"], abs=1e-12)
    assert rows[0.05]["pck_oracle"] == run_metrics["pck_oracle"]
    counts = [rows[t]["keypoints_per_object"] for t in sorted(rows)]
    assert all(a >= b for a, b in zip(counts, counts[1:])) and counts[0] > counts[-1]
    best = result["best"]["values"]["peak_threshold"]
    assert rows[best]["acc_pi6"] == max(r["acc_pi6"] for r in rows.values())
    tuned = load_settings(tmp_path / "tune" / "starmap_tuned.yaml")
    assert tuned.peak_threshold == pytest.approx(best) and tuned.min_keypoints == 3
    assert "# a comment that must survive" in (tmp_path / "tune" / "starmap_tuned.yaml").read_text()
    for name in ("tune.md", "tune.json", "tune_peak_threshold.png"):
        assert (tmp_path / "tune" / name).stat().st_size > 0
    table = [line for line in (tmp_path / "tune" / "tune.md").read_text().splitlines() if line.startswith("| ")]
    assert len(table) == 2 + len(result["rows"]) and table[0].startswith("| peak_threshold | acc_pi6 |")
    assert result["timing"]["crops"] == 12 and not result["cache_reused"] and cache.is_file()
    again = tune_bag(bag, bag, ["peak_threshold=0.05:0.45:0.1"], "acc_pi6", tmp_path / "tune2", params,
                     options, cache=cache, plots=False)
    assert again["cache_reused"] and again["rows"] == result["rows"]


def test_the_depth_solver_refinement_is_tunable(data, tmp_path):
    root, model, scenes, bag, params = data
    options = RunOptions(model=str(model), progress=False)
    result = tune_bag(bag, bag, ["depth_weight=0.3,1"], "med_err_deg", tmp_path / "tune", params, options,
                      plots=False)
    rows = {r["values"]["depth_weight"]: r["metrics"] for r in result["rows"]}
    predictions, _ = ev.load_predictions(root / "run")  # the run used the default, depth_weight 0.3
    run_metrics = ev.evaluate(predictions, ev.load_ground_truth(bag)[0])["all"]
    assert rows[0.3]["med_err_deg"] == pytest.approx(run_metrics["med_err_deg"], abs=1e-12)
    assert rows[1.0]["med_err_deg"] != rows[0.3]["med_err_deg"]  # the closed-form fit answers differently
    tuned = load_settings(tmp_path / "tune" / "starmap_tuned.yaml")
    assert tuned.depth_weight == result["best"]["values"]["depth_weight"]


def test_tune_cli_rejects_bad_requests(data, tmp_path, capsys):
    root, model, scenes, bag, params = data
    args = ["tune", str(bag), "--gt", str(bag), "--out", str(tmp_path / "t"), "--params", str(params),
            "--model", str(model), "--quiet"]
    assert cli_main(args + ["--param", "crop_scale=1:2:0.5"]) == 2
    assert "NAME one of" in capsys.readouterr().err
    assert cli_main(args + ["--param", "peak_threshold=0.1", "--metric", "accuracy"]) == 2
    assert "--metric must be one of" in capsys.readouterr().err
    assert cli_main(args + ["--param", "peak_threshold=2.0"]) == 2
    assert "peak_threshold" in capsys.readouterr().err and not (tmp_path / "t").exists()
