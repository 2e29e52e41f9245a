"""training.compare_reports: the paired comparison of two evaluation reports on the same objects."""

from __future__ import annotations

import json
import math

import pytest

from training.compare_reports import compare, load_errors, main


def _write(folder, errors, split="test", invalid=()):
    """objects.jsonl with one object per error (degrees; None = no solution), as training.evaluate writes it."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "objects.jsonl", "w", encoding="utf-8") as f:
        for i, deg in enumerate(errors):
            rad = None if deg is None else math.radians(deg)
            f.write(json.dumps({"split": split, "image": f"images/{split}/{i:06d}.png", "status": "ok",
                                "viewpoint_valid": i not in invalid,
                                "errors": {"predicted/depth": rad}, "sym_errors": {"predicted/depth": rad}}) + "\n")
    return folder


def test_paired_counts_accuracy_and_standard_error(tmp_path):
    # base right on 0-5, candidate right on 2-9: 2 objects right for the base only, 4 for the candidate only
    base = _write(tmp_path / "a", [10] * 6 + [50] * 4)
    cand = _write(tmp_path / "b", [50, 50] + [10] * 8)
    (row,) = compare(load_errors(base), load_errors(cand))
    assert (row.n, row.base_acc, row.candidate_acc) == (10, 0.6, 0.8)
    assert (row.base_only, row.candidate_only) == (2, 4)
    assert row.diff == pytest.approx(0.2) and row.se == pytest.approx(math.sqrt(6) / 10)
    assert row.base_median_deg == pytest.approx(10.0) and row.candidate_median_deg == pytest.approx(10.0)


def test_identical_models_differ_by_nothing_and_no_solution_counts_as_pi(tmp_path):
    errors = [5, None, 40, 12]
    base, cand = _write(tmp_path / "a", errors), _write(tmp_path / "b", errors)
    (row,) = compare(load_errors(base), load_errors(cand))
    assert row.diff == 0 and row.se == 0 and row.z == 0 and row.base_acc == 0.5
    assert load_errors(base)[("test", "images/test/000001.png")] == pytest.approx(math.pi)


def test_objects_without_a_valid_viewpoint_are_left_out(tmp_path):
    folder = _write(tmp_path / "a", [10, 10, 90], invalid=(2,))
    assert len(load_errors(folder)) == 2


def test_different_objects_are_refused(tmp_path):
    base = _write(tmp_path / "a", [10, 20, 30])
    cand = _write(tmp_path / "b", [10, 20])
    with pytest.raises(SystemExit, match="different objects"):
        compare(load_errors(base), load_errors(cand))


def test_missing_report_and_unknown_solver_name_the_fix(tmp_path):
    with pytest.raises(SystemExit, match="evaluate the model first"):
        load_errors(tmp_path / "nowhere")
    folder = _write(tmp_path / "a", [10])
    with pytest.raises(SystemExit, match="solvers here"):
        load_errors(folder, solver="predicted/pnp")


def test_cli_pools_reports_and_writes_the_table(tmp_path, capsys):
    _write(tmp_path / "a", [10, 50], split="test")
    _write(tmp_path / "a_real", [50, 50], split="realmesh")
    _write(tmp_path / "b", [10, 10], split="test")
    _write(tmp_path / "b_real", [50, 10], split="realmesh")
    out = tmp_path / "cmp.md"
    main(["--base", str(tmp_path / "a"), "--base", str(tmp_path / "a_real"), "--candidate", str(tmp_path / "b"),
          "--candidate", str(tmp_path / "b_real"), "--out", str(out)])
    text = capsys.readouterr().out
    assert "| test | 2 | 0.500 | 1.000 | +50.0 |" in text and "| realmesh | 2 | 0.000 | 0.500 | +50.0 |" in text
    assert out.read_text(encoding="utf-8") == text


def _data(folder, data):
    (folder / "report.json").write_text(json.dumps({"data": data}))
    return folder


def test_a_split_of_two_data_folders_gets_a_row_each(tmp_path, capsys):
    # the same split name and image names in two caches: pooled, they must not overwrite each other
    base = [_data(_write(tmp_path / "a1", [10, 50]), "data/one"),
            _data(_write(tmp_path / "a2", [10, 10, 50]), "data/two")]
    cand = [_data(_write(tmp_path / "b1", [10, 10]), "data/one"),
            _data(_write(tmp_path / "b2", [50, 10, 50]), "data/two")]
    main(["--base", str(base[0]), "--base", str(base[1]), "--candidate", str(cand[0]), "--candidate", str(cand[1])])
    rows = {line.split(" | ")[0][2:]: line.split(" | ")[1:4] for line in capsys.readouterr().out.splitlines()
            if line.startswith("| test")}
    assert rows == {"test (one)": ["2", "0.500", "1.000"], "test (two)": ["3", "0.667", "0.333"]}
    with pytest.raises(SystemExit, match="two of the pooled reports"):  # one report pooled twice
        main(["--base", str(base[0]), "--base", str(base[0]), "--candidate", str(cand[0]), "--candidate",
              str(cand[0])])
