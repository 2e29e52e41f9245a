"""The depth-solver grid: its choice rule, and rows that score exactly as the evaluation does at each setting."""

from __future__ import annotations

import json

import numpy as np
import pytest

from starmap_ros.core.keypoint_ids import load_templates
from starmap_ros.runtime.package_files import resolve_model_path
from training.eval_objects import EvalConfig, evaluate_records
from training.evaluate import PredictorRunner, onnx_predictor
from training.records import read_records
from training.solver_grid import choose_setting, error_figures, main
from training.synthetic.generate import GenerateConfig, generate_dataset


def _row(weight, max_deg, seen18, seen_med, novel6, novel_med):
    return {"depth_weight": weight, "refine_max_deg": max_deg,
            "seen": {"acc_pi6": 0.7, "acc_pi18": seen18, "med_err_deg": seen_med},
            "novel": {"acc_pi6": novel6, "acc_pi18": 0.05, "med_err_deg": novel_med}}


def test_the_choice_never_costs_novel_categories():
    rows = [_row(1.0, 0.0, 0.25, 16.0, 0.30, 55.0),
            _row(0.1, 180.0, 0.35, 14.0, 0.28, 54.0),   # best seen, but novel Acc@pi/6 falls
            _row(0.2, 30.0, 0.33, 14.5, 0.31, 56.0),    # novel MedErr rises
            _row(0.3, 30.0, 0.30, 15.0, 0.30, 55.0),
            _row(0.3, 20.0, 0.30, 15.0, 0.31, 54.0)]    # ties the row above: the smaller trust region wins
    chosen = choose_setting(rows)
    assert (chosen["depth_weight"], chosen["refine_max_deg"]) == (0.3, 20.0)
    assert choose_setting(rows[:3]) is rows[0]  # nothing is harmless: the closed-form fit stays


def test_error_figures_count_failures_as_pi():
    figures = error_figures(np.array([0.1, 0.2, np.pi, 0.05]))
    assert figures == {"acc_pi6": 0.75, "acc_pi18": 0.5, "med_err_deg": pytest.approx(np.degrees(0.15)), "n": 4}


@pytest.fixture(scope="module")
def caches(tmp_path_factory):
    root = tmp_path_factory.mktemp("solver_grid")
    generate_dataset(root / "seen", GenerateConfig(train=0, val=8, test=0, novel=0, size=160, seed=21,
                                                   template_instances=4), workers=0, chunk=4, progress=False)
    generate_dataset(root / "novel", GenerateConfig(train=0, val=0, test=0, novel=6, size=160, seed=22,
                                                    template_instances=4), workers=0, chunk=4, progress=False)
    return root


def _evaluated(data, split, config):
    predictor, spec, _ = onnx_predictor(resolve_model_path(""), 1)
    records = read_records(str(data / f"{split}.jsonl"))
    objects = evaluate_records(PredictorRunner(spec, predictor), records, str(data),
                               load_templates(str(data / "templates.json")), config, progress=False)
    errors = [np.pi if o["sym_errors"]["predicted/depth"] is None else o["sym_errors"]["predicted/depth"]
              for o in objects]
    return error_figures(np.asarray(errors))


def test_grid_rows_score_as_the_evaluation(caches, tmp_path):
    out = tmp_path / "grid"
    result = main(["--model", str(resolve_model_path("")), "--seen", f"{caches / 'seen'}:val",
                   "--novel", f"{caches / 'novel'}:novel", "--out", str(out), "--depth-weights", "0.3",
                   "--max-degs", "30", "--threads", "1", "--no-progress"])
    rows = json.loads((out / "grid.json").read_text())["rows"]
    assert [(r["depth_weight"], r["refine_max_deg"]) for r in rows] == [(1.0, 0.0), (0.3, 30.0)]
    assert (out / "grid.md").read_text().count("\n| ") == 4 and (out / "grid.png").stat().st_size > 0
    assert result["chosen"] in rows
    for row in rows:
        config = EvalConfig(depth_weight=row["depth_weight"], refine_max_deg=row["refine_max_deg"])
        assert row["seen"] == pytest.approx(_evaluated(caches / "seen", "val", config))
        assert row["novel"] == pytest.approx(_evaluated(caches / "novel", "novel", config))


def test_missing_split_is_named(tmp_path):
    with pytest.raises(SystemExit, match="confidence-data"):
        main(["--model", str(resolve_model_path("")), "--seen", f"{tmp_path}:val", "--novel", f"{tmp_path}:novel",
              "--out", str(tmp_path / "grid")])
