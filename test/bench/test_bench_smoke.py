"""The benchmark suite end to end: ``python -m bench.run --quick`` writes a JSON with every section and a
Markdown report that renders every table (the figures themselves are not checked: this is a smoke run)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench.run import SECTIONS

REPO = Path(__file__).resolve().parents[2]
DOMAIN_ID = 96
STATUSES = {"PASS", "MISS", "PENDING", "NOT MEASURED"}
HEADINGS = (
    "## Machine",
    "## Targets",
    "## Model latency per crop",
    "## Presets: speed and accuracy",
    "## Roofline",
    "## Node overhead",
    "## Decode + viewpoint solve + keypoint ids",
    "## Crop cost: perspective-correct vs affine",
    "## Bag tools",
    "## Synthetic generation and training",
)


@pytest.mark.slow
def test_quick_bench_writes_every_section(tmp_path):
    report = REPO / "BENCHMARKS.md"
    before = report.stat().st_mtime_ns if report.exists() else None
    done = subprocess.run(
        [sys.executable, "-m", "bench.run", "--quick", "--out", str(tmp_path), "--domain-id", str(DOMAIN_ID)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((tmp_path / "benchmarks.json").read_text(encoding="utf-8"))
    assert results["mode"] == "quick" and results["errors"] == []
    for section in SECTIONS:
        assert section in results, section
    assert results["machine"]["cpu"]["logical_cpus"] >= 1
    latency = results["model_latency"]["tiny"]["batches"]
    assert set(latency) == {"1", "8"}
    for figures in latency.values():
        for stats in figures["per_crop_ms"].values():
            assert 0 < stats["min"] <= stats["median"] <= stats["max"]
        assert figures["max_abs_diff_vs_torch"]["ort_fp32"] < 1e-4  # the same weights in both runtimes
    assert set(results["node_overhead"]["tiny"]["blocks"]) == {"1", "8"}
    assert results["roofline"]["fp32_peak"]["peak_gflops"] > 0
    assert results["bag_tools"]["presets"]["tiny"]["tune"]["values"] == 50
    targets = results["targets"]
    assert {t["status"] for t in targets} <= STATUSES
    assert any(t["target"].startswith("node overhead") for t in targets)
    markdown = (tmp_path / "BENCHMARKS.md").read_text(encoding="utf-8")
    for heading in HEADINGS:
        assert heading in markdown, heading
    table_rows = [line for line in markdown.splitlines() if line.startswith("| ") and "**" in line]
    assert len(table_rows) == len(targets)
    after = report.stat().st_mtime_ns if report.exists() else None
    assert after == before  # quick mode leaves the repository's BENCHMARKS.md alone
