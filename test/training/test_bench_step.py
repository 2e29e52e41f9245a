"""bench.generation's new-step vs current-step training measurement (issue 13) on the tiny preset."""

from __future__ import annotations

from bench.generation import measure_generation, measure_step_comparison


def test_step_comparison_reports_both_variants(tmp_path):
    measure_generation(tmp_path, 4, size=64)
    result = measure_step_comparison(tmp_path, "tiny", 2, 2, 1, rounds=1)
    assert result["current"]["step"] == "current" and result["new"]["step"] == "new"
    assert result["current"]["precision"] == "cpu float32"
    assert result["new"]["images_per_s"]["median"] > 0 and result["speedup"] > 0
    assert (tmp_path / "memmap" / "train.u8").exists()  # the new step reads the pre-decoded cache
