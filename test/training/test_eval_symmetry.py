"""The evaluation reports plain and symmetry-aware errors side by side (issue 13)."""

from __future__ import annotations

import math

from training.eval_report import symmetry_table_lines
from training.eval_summary import rotation_summary


def _object(category, plain, aware):
    return {"category": category, "viewpoint_valid": True, "errors": {"predicted/depth": plain},
            "sym_errors": {"predicted/depth": aware}}


def test_symmetric_flip_counts_as_right_only_in_the_symmetry_aware_figures():
    # a table seen from the back (plain error pi, symmetry-aware 0), a chair 10 deg off, a failure
    objects = [_object("diningtable", math.pi, 0.0), _object("chair", math.radians(10), math.radians(10)),
               _object("chair", None, None)]
    plain = rotation_summary(objects, "predicted/depth")
    aware = rotation_summary(objects, "predicted/depth", "sym_errors")
    assert plain["diningtable"]["acc_pi6"] == 0.0 and aware["diningtable"]["acc_pi6"] == 1.0
    assert plain["overall"]["acc_pi6"] == aware["overall"]["acc_pi6"] - 1 / 3
    assert aware["chair"]["n_failed"] == 1 and aware["chair"]["acc_pi6"] == 0.5
    split = {"categories": ["chair", "diningtable"], "rotation": {"predicted/depth": plain},
             "rotation_sym": {"predicted/depth": aware}}
    lines = symmetry_table_lines(split)
    row = next(line for line in lines if line.startswith("| diningtable"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == "0.000" and cells[6] == "1.000"  # Acc@pi/6 plain vs symmetry-aware


def test_old_reports_without_symmetry_aware_figures_render_no_table():
    assert symmetry_table_lines({"categories": [], "rotation": {}}) == []
