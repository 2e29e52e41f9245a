"""The filter grid: figures per setting, and a no-op setting that scores exactly as the unfiltered output."""

from __future__ import annotations

import json
import shutil

import pytest

from starmap_ros.runtime.package_files import resolve_model_path
from training.filter_grid import main, setting_figures


def _figures(med: float, jitter: float) -> dict:
    return {"med_err_deg": med, "jitter_median_deg": jitter}


def test_setting_figures_are_the_cut_the_pooled_change_and_the_worst_sequence():
    report = {"orbit_seed0": {"none": _figures(10.0, 3.0), "so3": _figures(9.0, 1.0)},
              "turn_seed0": {"none": _figures(12.0, 2.0), "so3": _figures(14.5, 1.0)},
              "all_orbit": {"none": _figures(10.0, 3.0), "so3": _figures(9.0, 1.0)},
              "all_turn": {"none": _figures(12.0, 2.0), "so3": _figures(14.5, 0.5)},
              "all": {"none": _figures(11.0, 2.5), "so3": _figures(10.0, 1.0)}}
    row = setting_figures(report)
    assert row["jitter_cut"] == {"all_orbit": 3.0, "all_turn": 4.0, "all": 2.5}
    assert row["med_err_change_deg"] == {"all_orbit": pytest.approx(-1.0), "all_turn": pytest.approx(2.5),
                                         "all": pytest.approx(-1.0)}
    assert row["largest_rise_deg"] == pytest.approx(2.5)  # the turn got worse although the pool improved


def test_a_grid_without_smoothing_scores_as_the_raw_output(tmp_path):
    # a copy without its confidence file: every measurement has confidence 1, so gain 1 with no velocity, no
    # follow ramp and a gate of 180 deg passes each estimate through unchanged
    model = tmp_path / "model.onnx"
    shutil.copy(resolve_model_path(""), model)
    out = tmp_path / "grid"
    assert main(["--out", str(out), "--model", str(model), "--kinds", "orbit", "turn", "--seeds", "3",
                 "--frames", "4", "--threads", "1", "--gains", "1", "0.3", "--velocity-gains", "0", "0.05",
                 "--follow-degs", "0", "30", "--gate-deg", "180"]) == 0
    rows = json.loads((out / "grid.json").read_text())["rows"]
    assert len(rows) == 8
    (identity,) = [r for r in rows if r["gain"] == 1 and r["velocity_gain"] == 0 and r["follow_deg"] == 0]
    assert identity["jitter_cut"] == {"all_orbit": pytest.approx(1.0), "all_turn": pytest.approx(1.0),
                                      "all": pytest.approx(1.0)}
    assert all(v == pytest.approx(0.0, abs=1e-9) for v in identity["med_err_change_deg"].values())
    assert identity["largest_rise_deg"] == pytest.approx(0.0, abs=1e-9)
    assert any(r["jitter_cut"]["all"] != pytest.approx(1.0) for r in rows if r["gain"] < 1)
    assert "0.3 (default)" in (out / "grid.md").read_text()


def test_an_invalid_setting_is_refused_before_any_rendering(tmp_path, capsys):
    assert main(["--out", str(tmp_path), "--gains", "0"]) == 2
    assert "gain must be in (0, 1]" in capsys.readouterr().err
