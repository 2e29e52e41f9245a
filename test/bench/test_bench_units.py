"""Fast checks of the suite's parts: statistics, the cpuinfo parser, the ONNX FLOP count, target margins and
the Markdown of a hand-made results dict."""

from __future__ import annotations

import numpy as np
import pytest

from bench.machine import parse_cpuinfo
from bench.report import render_markdown
from bench.roofline import onnx_gflop
from bench.targets import evaluate_targets, margin_text
from bench.timing import inverted, measure_interleaved, scaled, summarize
from test.runtime.tiny_model import build_conv_model, conv_model_gflops

CPUINFO = """processor\t: 0
model name\t: Example CPU @ 2.0GHz
flags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512_vnni amx_int8
physical id\t: 0
core id\t\t: 0

processor\t: 1
model name\t: Example CPU @ 2.0GHz
flags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512_vnni amx_int8
physical id\t: 0
core id\t\t: 0

processor\t: 2
model name\t: Example CPU @ 2.0GHz
physical id\t: 0
core id\t\t: 1
"""


def test_summaries():
    stats = summarize([3.0, 1.0, 2.0, 10.0])
    assert stats == {"median": 2.5, "min": 1.0, "max": 10.0, "n": 4}
    assert scaled(stats, 0.5)["max"] == 5.0
    per_s = inverted(summarize([2.0, 4.0]), 1000.0)
    assert per_s["min"] == 250.0 and per_s["max"] == 500.0
    with pytest.raises(ValueError, match="no measurements"):
        summarize([])


def test_interleaved_rounds_rotate_the_order():
    calls = []
    times = measure_interleaved({"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}, 3, warmup=1)
    assert calls == ["a", "b", "a", "b", "b", "a", "a", "b"]
    assert [len(v) for v in times.values()] == [3, 3]


def test_cpuinfo_parser_counts_cores_and_flags():
    cpu = parse_cpuinfo(CPUINFO)
    assert cpu["model"] == "Example CPU @ 2.0GHz"
    assert (cpu["logical_cpus"], cpu["physical_cores"]) == (3, 2)
    assert cpu["isa_flags"] == ["sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_vnni", "amx_int8"]


def test_onnx_flop_count_matches_the_conv_formula(tmp_path):
    path = build_conv_model(tmp_path / "conv.onnx", 64, 16, width=32, depth=2)
    assert onnx_gflop(path) == pytest.approx(conv_model_gflops(64, 16, 32, 2), rel=1e-12)


def test_margins_say_pass_or_by_how_much():
    assert margin_text(2.6, 1.3, ">=") == "2.00x the minimum"
    assert margin_text(1.0, 2.5, ">=") == "60% short (needs 2.50x)"
    assert margin_text(0.05, 0.10, "<=") == "at 0.50x the maximum"
    assert margin_text(0.30, 0.10, "<=") == "3.00x the maximum"


def _stats(median: float) -> dict:
    return {"median": median, "min": median * 0.9, "max": median * 1.2, "n": 5}


def test_targets_and_markdown_of_a_results_dict():
    per_crop = {
        "torch_eager": _stats(10.0),
        "ort_fp32": _stats(5.0),
        "ort_int8": _stats(4.0),
        "ort_fp32_spin": _stats(4.5),
    }
    latency = {
        "x": {
            "gflop_per_crop": 1.0,
            "batches": {
                "1": {
                    "per_crop_ms": per_crop,
                    "max_abs_diff_vs_torch": {"ort_fp32": 1e-7, "ort_int8": 1e-2},
                    "ratios": {
                        "ort_fp32_speedup_vs_torch": 2.0,
                        "int8_speedup_vs_fp32": 1.25,
                        "spinning_speedup_vs_fp32": 5 / 4.5,
                    },
                }
            },
        }
    }
    results = {
        "command": "python -m bench.run",
        "mode": "full",
        "started": "now",
        "wall_s": 60.0,
        "machine": {
            "cpu": {"model": "m", "physical_cores": 2, "logical_cpus": 2, "isa_flags": ["avx2"]},
            "usable_cpus": 2,
            "memory_gib": 8.0,
            "load_average_1_5_15": [0.1, 0.2, 0.3],
            "platform": "p",
            "python": "3",
            "libraries": {"numpy": "2"},
            "threads": 2,
            "thread_environment": {},
        },
        "model_latency": latency,
        "accuracy": {"status": "pending", "reason": "pending trained model"},
        "bag_tools": {"not_measured": "bag tools absent"},
    }
    targets = evaluate_targets(results)
    by_target = {t["target"]: t for t in targets}
    assert by_target["ORT FP32 >= 1.3x faster than PyTorch eager"]["status"] == "PASS"
    assert by_target["INT8 >= 2.5x faster than FP32"]["status"] == "MISS"
    assert by_target["INT8 Acc@pi/6 within 2 points of FP32"]["status"] == "PENDING"
    assert by_target["tune over 50 values <= 1.5x one pass"]["status"] == "NOT MEASURED"
    results["targets"] = targets
    markdown = render_markdown(results)
    assert "| x | 1.00 | 1 | 10.00 [9.00 - 12.00] | 5.00 [4.50 - 6.00]" in markdown
    assert "not measured: bag tools absent" in markdown
    assert markdown.count("**MISS**") == 1 and np.isfinite(results["wall_s"])
    assert "Trained models" not in markdown
    results["model_table"] = {"path": "reports/model_table/model_table.md",
                              "text": "# Accuracy and latency\n\n| model | ms/crop |\n| --- | --- |\n| a | 1.00 |\n"}
    markdown = render_markdown(results)
    assert "## Trained models: accuracy and latency" in markdown and "| a | 1.00 |" in markdown
    assert "# Accuracy and latency\n" not in markdown  # the included file's own title is dropped


def test_gflop_of_the_shipped_model_with_computed_padding():
    """The Lite0 encoder's "same" padding is computed in the graph (Shape / Concat): plain shape inference
    leaves the stem's shapes unknown; the constant-folded fallback counts them (about 0.24 GFLOP at 128 px, the
    convolutions' cost growing with the crop's area)."""
    from bench.roofline import onnx_gflop
    from starmap_ros.runtime.package_files import resolve_model_path
    from starmap_ros.runtime.session import StarMapSession

    path = resolve_model_path("")
    expected = 0.245 * (StarMapSession(path, threads=1).spec.input_size / 128) ** 2
    assert 0.85 * expected < onnx_gflop(path) < 1.15 * expected
