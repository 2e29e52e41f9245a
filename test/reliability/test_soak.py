"""The soak harness: its figures and bounds on made-up records, and a seconds-long smoke run of the real CLI
(``python -m starmap_ros.tools.soak``, the same command as ``make soak``) against a real node process."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from starmap_ros.tools.node_driver import Diagnostics
from starmap_ros.tools.soak import frame_boxes, parse_args
from starmap_ros.tools.soak_report import (
    RunRecord,
    SoakConfig,
    accounting_figures,
    check_bounds,
    memory_figures,
    write_report,
)

DOMAIN_ID = 85


def _diag(**values) -> Diagnostics:
    return Diagnostics(0.0, 0, "", {k: str(v) for k, v in values.items()})


def test_accounting_needs_every_received_image_explained():
    full = _diag(
        received_images_total=100,
        frames_total=90,
        dropped_frame_replaced=8,
        pending_images=2,
        dropped_box_too_small=40,
    )
    figures = accounting_figures(full, sent=103)
    assert figures["accounted"] and figures["lost_in_transport"] == 3
    assert figures["box_drops"] == {"box_too_small": 40}  # boxes are not images
    missing = _diag(received_images_total=100, frames_total=90, dropped_frame_replaced=8)
    assert not accounting_figures(missing, sent=100)["accounted"]
    assert not accounting_figures(None, sent=100)["accounted"]


def test_memory_growth_compares_the_end_with_the_post_warm_up_baseline():
    samples = [(t * 0.5, 100_000 + (50_000 if t < 4 else 0) + 100 * t) for t in range(40)]  # warm-up spike
    record = RunRecord([], samples, 0.0, 2.0)
    figures = memory_figures(record)
    assert abs(figures["rss_mib_baseline"] - (100_000 + 100 * 5.5) / 1024) < 1.0
    assert 0.0 < figures["rss_growth"] < 0.05
    leaking = RunRecord([], [(t * 0.5, 100_000 + 2_000 * t) for t in range(40)], 0.0, 2.0)
    assert memory_figures(leaking)["rss_growth"] > 0.05


def test_bounds_and_report(tmp_path):
    config = SoakConfig(seconds=10, warmup=2, out=str(tmp_path))
    figures = {
        "model": "tiny",
        "diagnostics_max_gap_s": 1.1,
        "latency_ms_p99": 40.0,
        "accounted": True,
        "rss_growth": 0.01,
        "node_exit_status": 0,
    }
    bounds = check_bounds(config, figures)
    assert all(bounds.values())
    assert not check_bounds(config, {**figures, "diagnostics_max_gap_s": 3.0})["diagnostics_on_time"]
    assert not check_bounds(config, {**figures, "latency_ms_p99": None})["latency_p99"]
    assert not check_bounds(config, {**figures, "node_exit_status": None})["clean_shutdown"]
    json_path, md_path = write_report(tmp_path, config, figures, {**bounds, "memory_growth": False})
    assert json.loads(json_path.read_text())["passed"] is False
    assert "| memory_growth | <= 5% | FAIL |" in md_path.read_text()


def test_config_checks_and_boxes_inside_the_image():
    with pytest.raises(ValueError, match="--warmup"):
        SoakConfig(seconds=5, warmup=5)
    with pytest.raises(SystemExit):
        parse_args(["--rate", "0"])
    assert parse_args(["--seconds", "8"]).warmup == 2.0
    boxes = frame_boxes(SoakConfig())
    assert (
        boxes.shape == (5, 4) and boxes.min() >= 0 and boxes[:, 2].max() <= 640 and boxes[:, 3].max() <= 480
    )


@pytest.mark.slow
def test_soak_smoke_run(tmp_path):
    # A few seconds cannot show a leak (the allocator is still growing its pools), so the memory and latency
    # bounds are loosened here; the 60 s run keeps the 5 % and 500 ms bounds.
    out = tmp_path / "soak"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "starmap_ros.tools.soak",
            "--seconds",
            "7",
            "--warmup",
            "2",
            "--domain-id",
            str(DOMAIN_ID),
            "--out",
            str(out),
            "--max-rss-growth",
            "0.25",
            # A seconds-long run on a busy 2-core CI machine sees start-up stalls; the latency bound of the
            # real soak (500 ms p99 over 60 s, `make soak`) is checked there, not in this smoke run.
            "--max-p99-ms",
            "3000",
        ],
        capture_output=True,
        text=True,
        timeout=180,
    )
    report = json.loads((out / "soak.json").read_text())
    assert result.returncode == 0, result.stdout + result.stderr + (out / "node.log").read_text()
    figures = report["figures"]
    assert report["passed"] and figures["accounted"] and figures["node_exit_status"] == 0
    assert 150 <= figures["sent"] <= 215 and figures["answered"] > 0 and figures["diagnostics_messages"] >= 4
    assert figures["model"].startswith(("tiny generated", "shipped"))
    assert (out / "soak.md").read_text().startswith("# Soak: 7 s, 640x480 rgb8 at 30 Hz, 5 detections")
