"""``training.filter_bags``: both demo bags, both filter settings, through starmap-bag run and eval."""

from __future__ import annotations

import json

import pytest
import yaml

from test.bag.bag_factory import tiny_model
from training.filter_bags import main


def test_filter_bags_writes_the_table_of_both_bags_and_settings(tmp_path):
    model = tiny_model(tmp_path)
    out, work = tmp_path / "report", tmp_path / "work"
    argv = [
        "--out",
        str(out),
        "--work",
        str(work),
        "--frames",
        "3",
        "--width",
        "96",
        "--height",
        "72",
        "--seed",
        "2",
        "--model",
        str(model),
    ]
    assert main(argv) == 0
    report = json.loads((out / "filter_bags.json").read_text())
    for motion, objects in (("orbit", 3), ("turn", 1)):
        for setting in ("none", "so3"):
            figures = report["bags"][motion][setting]
            assert 0 < figures["n"] <= 3 * objects and figures["model"] == str(model)
            summary = json.loads((work / f"{motion}_{setting}" / "summary.json").read_text())
            assert summary["refine"]["temporal_filter"] == setting
            assert summary["inputs"]["camera_info_topic"] == "/camera/camera_info"  # perspective crops
            errors = json.loads((work / f"{motion}_{setting}" / "eval" / "eval.json").read_text())["errors_deg"]
            flat = [180.0 if e is None else e for values in errors.values() for e in values]
            assert figures["mean_err_deg"] == pytest.approx(sum(flat) / len(flat))
    for setting in ("none", "so3"):
        values = yaml.safe_load((work / f"params_{setting}.yaml").read_text())["/**/starmap_node"]["ros__parameters"]
        assert values["temporal_filter"] == setting and values["use_camera_info"] is True
    text = (out / "filter_bags.md").read_text()
    assert "mean error (deg)" in text and "| orbit | so3 |" in text and "| turn | cut (none / so3) |" in text
    assert "python -m training.filter_bags --out" in text and len(report["commands"]) == 8


def test_mean_error_counts_a_missing_estimate_as_180_deg():
    from training.filter_bags import mean_error_deg

    assert mean_error_deg({"car": [10.0, None], "bus": [20.0]}) == pytest.approx(70.0)
    assert mean_error_deg({"car": []}) is None
