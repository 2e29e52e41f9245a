"""The crop-cost section of ``make bench``: ``bench.crop_cost`` measured through the suite's section runner and
rendered as BENCHMARKS.md's "Crop cost" table."""

from __future__ import annotations

from types import SimpleNamespace

from bench.report_sections import crop_section
from bench.run import RUNNERS, SECTIONS, plan_for


def _stats(median: float) -> dict:
    return {"median": median, "min": 0.5 * median, "max": 2.0 * median, "n": 3}


def test_crop_table_renders_each_case_with_its_ratio():
    rows = [{"image": "640x480", "case": case, "crop_size": 256, "boxes": 8, "fov_deg": 90.0,
             "per_crop_ms": _stats(ms), "ratio_to_affine": ms / 0.2}
            for case, ms in (("affine", 0.2), ("perspective", 0.25), ("perspective_plumb_bob", 0.9))]
    lines = crop_section({"rows": rows})
    assert lines[0] == "## Crop cost: perspective-correct vs affine"
    assert "a 90-degree camera" in lines[2]
    table = [line for line in lines if line.startswith("| 640x480")]
    assert len(table) == 3
    assert "| 0.200 [0.100 - 0.400] | 1.00x |" in table[0]
    assert "`cv2.warpPerspective`" in table[1] and table[1].endswith("| 1.25x |")
    assert table[2].endswith("| 4.50x |")


def test_the_suite_measures_the_crop_cost_section():
    assert "crop_cost" in SECTIONS
    args = SimpleNamespace(quick=True, presets=None, repeats=2, threads=1)
    plan = plan_for(args)
    results: dict = {}
    RUNNERS["crop_cost"](plan, {}, results)
    rows = results["crop_cost"]["rows"]
    assert [r["case"] for r in rows] == ["affine", "perspective", "perspective_plumb_bob"]
    assert all(r["image"] == "640x480" and r["per_crop_ms"]["n"] == 2 for r in rows)
    assert rows[0]["ratio_to_affine"] == 1.0
    assert all(0 < r["per_crop_ms"]["min"] <= r["per_crop_ms"]["median"] for r in rows)
    assert len([line for line in crop_section(results["crop_cost"]) if line.startswith("| 640x480")]) == 3
