"""training.model_card --confidence-report: the calibration figures per split, read from training.calibrate's
report or from a confidence model's info.metrics, with the aim judged per split."""

from __future__ import annotations

import json

import pytest

from training.model_card import confidence_card_lines


def _report(tmp_path, wrap: bool = False):
    metrics = {"evaluated_on": "test",
               "all": {"n": 10, "positive_rate": 0.5, "ece": 0.04, "ece_noise_floor": 0.031, "auroc": 0.9,
                       "acc_at_coverage": {"0.5": 0.8, "0.8": 0.625, "1.0": 0.5}},
               "group:novel": {"n": 4, "positive_rate": 0.25, "ece": 0.2, "auroc": 0.6,
                               "acc_at_coverage": {"0.5": 0.5, "0.8": 0.25, "1.0": 0.25}}}
    path = tmp_path / ("model.confidence.json" if wrap else "report.json")
    path.write_text(json.dumps({"format": "starmap_confidence", "info": {"metrics": metrics}} if wrap else metrics))
    return str(path)


@pytest.mark.parametrize("wrap", [False, True])
def test_confidence_table_has_a_row_per_split_with_the_figures(tmp_path, wrap):
    lines = confidence_card_lines(_report(tmp_path, wrap))
    rows = [line for line in lines if line.startswith("| ")][1:]  # after the header
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows[1:]]  # after the separator
    assert cells == [["all", "10", "0.500", "0.040", "0.031", "0.900", "0.800", "0.625", "0.500", "met", "- / -"],
                     ["novel", "4", "0.250", "0.200", "-", "0.600", "0.500", "0.250", "0.250", "not met", "- / -"]]
    assert "role `test`" in lines[0]


def test_a_file_without_metrics_is_refused_by_name(tmp_path):
    path = tmp_path / "empty.json"
    path.write_text("{}")
    with pytest.raises(SystemExit, match="empty.json"):
        confidence_card_lines(str(path))


def test_update_replaces_only_the_confidence_section(tmp_path):
    from training.model_card import main

    card = tmp_path / "MODEL_CARD.md"
    card.write_text("# Card\n\n## Accuracy\n\nkept\n\n### Confidence\n\nstale | 0.868 |\n\n### INT8\n\nalso kept\n\n"
                    "## Limitations\n\n- one\n")
    report = _report(tmp_path)
    assert main(["--update-confidence", str(card), "--confidence-report", report]) == 0
    first = card.read_text()
    assert first.index("## Accuracy") < first.index("## Orientation confidence") < first.index("## Limitations")
    assert "kept" in first and "also kept" in first and "- one" in first and "| novel | 4 |" in first
    assert "stale" not in first and "### Confidence" not in first  # the evaluation's copy of an older fit is gone
    main(["--update-confidence", str(card), "--confidence-report", report])  # again: replaced, not added twice
    assert card.read_text() == first


def test_the_table_scores_a_symmetry_aware_confidence_against_the_plain_error_too(tmp_path):
    metrics = {"evaluated_on": "test", "error": "symmetry",
               "all": {"n": 10, "positive_rate": 0.6, "ece": 0.04, "auroc": 0.9, "acc_at_coverage": {},
                       "plain_label": {"positive_rate": 0.5, "auroc": 0.8}}}
    path = tmp_path / "report.json"
    path.write_text(json.dumps(metrics))
    lines = confidence_card_lines(str(path))
    assert "P(symmetry-aware orientation error < 30 deg)" in lines[0]
    assert lines[-1].rstrip("| ").endswith("0.500 / 0.800")


def test_a_novel_split_scored_leaving_each_category_out_gets_its_own_row(tmp_path):
    path = _report(tmp_path)
    metrics = json.loads(open(path).read())
    metrics["group:novel"]["leave_one_category_out"] = {
        "n": 4, "positive_rate": 0.25, "ece": 0.045, "auroc": 0.86, "acc_at_coverage": {"0.5": 0.5},
        "offsets": {"bed": -1.2}}
    open(path, "w").write(json.dumps(metrics))
    rows = [line for line in confidence_card_lines(path) if line.startswith("| novel")]
    cells = [[c.strip() for c in row.strip("|").split("|")] for row in rows]
    assert cells[1] == ["novel, each category's offset fitted without it", "4", "0.250", "0.045", "-", "0.860", "0.500",
                        "-", "-", "met", "-"]
