"""The evaluation report's Confidence section, from the calibration metrics stored in the model's JSON."""

from __future__ import annotations

import numpy as np

from starmap_ros.core.confidence import FEATURE_NAMES, ConfidenceModel
from training.confidence_metrics import confidence_metrics
from training.confidence_report import confidence_lines, confidence_model_info, write_confidence_plots
from training.eval_report import markdown


def _model_with_metrics(metrics) -> ConfidenceModel:
    f = len(FEATURE_NAMES)
    return ConfidenceModel(FEATURE_NAMES, np.zeros(f), np.ones(f), np.zeros(f), 0.0, [0.5], [np.eye(3) * 0.1],
                           info={"n_train": 30, "n_calib": 30, "metrics": metrics})


def test_the_section_and_plots_appear_only_with_a_confidence_json(tmp_path):
    rng = np.random.default_rng(0)
    p = rng.uniform(0, 1, 200)
    errors = np.where(rng.uniform(0, 1, 200) < p, 0.1, 1.0)  # calibrated by construction
    metrics = {"evaluated_on": "test", "all": confidence_metrics(p, errors),
               "group:novel": confidence_metrics(p[:100], errors[:100])}
    model = tmp_path / "m.onnx"
    report = {"model": str(model), "data": "d", "templates": "t", "input_size": 64, "output_size": 16,
              "config": {"threshold": 0.05, "flip_test": False, "alpha": 0.1}, "splits": {}}
    assert confidence_model_info(str(model)) is None and "## Confidence" not in markdown(report)
    _model_with_metrics(metrics).save(tmp_path / "m.confidence.json")
    info = confidence_model_info(str(model))
    text = markdown(report)
    assert "## Confidence" in text and "m.confidence.json" in text
    lines = [line for line in confidence_lines(info) if line.startswith("| novel") or line.startswith("| all")]
    assert len(lines) == 2
    novel = lines[0] if lines[0].startswith("| novel") else lines[1]
    assert f"{metrics['group:novel']['auroc']:.3f}" in novel and f"{metrics['group:novel']['ece']:.3f}" in novel
    paths = write_confidence_plots(info, str(tmp_path))
    assert sorted(p.rsplit("/", 1)[1] for p in paths) == ["confidence_all.png", "confidence_novel.png"]
    assert all((tmp_path / name).stat().st_size > 1000 for name in ("confidence_all.png", "confidence_novel.png"))


def test_a_fit_with_an_unseen_category_offset_shows_its_leave_one_category_out_row():
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 1, 100)
    errors = np.where(rng.uniform(0, 1, 100) < p, 0.1, 1.0)
    loco = {**confidence_metrics(p * 0.5, errors), "offsets": {"bed": -1.2, "boat": -1.0}}
    metrics = {"evaluated_on": "test", "group:novel": {**confidence_metrics(p, errors),
                                                      "leave_one_category_out": loco}}
    info = {"path": "m.confidence.json", "n_train": 30, "n_calib": 30, "n_unseen_fit": 40,
            "unseen_fit_categories": ["bed", "boat"], "metrics": metrics}
    lines = confidence_lines(info)
    row = next(line for line in lines if line.startswith("| novel, each category's offset fitted without it"))
    assert f"{loco['ece']:.3f}" in row and f"{loco['auroc']:.3f}" in row
    assert any("40 held-out novel-category objects (bed, boat)" in line for line in lines)
    del info["n_unseen_fit"], metrics["group:novel"]["leave_one_category_out"]
    assert not any("offset fitted" in line for line in confidence_lines(info))
