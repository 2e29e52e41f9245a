"""BENCHMARKS.md's per-area tables: model latency, presets, roofline, node overhead, decode cost, crop cost,
bag tools.

Each ``*_section`` takes its part of the suite's results dict and returns Markdown lines; every figure is
"median [min - max]" over the repeats of the run (``fmt``). ``bench.report`` assembles the page.
"""

from __future__ import annotations

from starmap_ros.core.tables import markdown_table

BACKEND_NAMES = {
    "torch_eager": "PyTorch eager",
    "ort_fp32": "ORT FP32",
    "ort_int8": "ORT INT8",
    "ort_fp32_spin": "ORT FP32 spinning",
}


PART_LABELS = (("decode", "decode"), ("ids", "ids"), ("solve", "solve"), ("solve_closed_form", "solve closed-form"))


def fmt(stats: dict | None, digits: int = 2) -> str:
    """'median [min - max]' of a summary, or 'n/a'."""
    if not stats:
        return "n/a"
    return f"{stats['median']:.{digits}f} [{stats['min']:.{digits}f} - {stats['max']:.{digits}f}]"


def latency_section(latency: dict) -> list[str]:
    rows = []
    for preset, result in latency.items():
        for batch, fig in result["batches"].items():
            per = fig["per_crop_ms"]
            ratios, diffs = fig["ratios"], fig["max_abs_diff_vs_torch"]
            rows.append(
                [
                    preset,
                    f"{result['gflop_per_crop']:.2f}",
                    batch,
                    *[fmt(per.get(b)) for b in BACKEND_NAMES],
                    f"{ratios['ort_fp32_speedup_vs_torch']:.2f}x",
                    f"{ratios['int8_speedup_vs_fp32']:.2f}x" if "int8_speedup_vs_fp32" in ratios else "n/a",
                    " / ".join(f"{diffs[k]:.1e}" for k in ("ort_fp32", "ort_int8") if k in diffs),
                ]
            )
    header = [
        "Preset",
        "GFLOP/crop",
        "Batch",
        *[f"{n} ms/crop" for n in BACKEND_NAMES.values()],
        "FP32 vs eager",
        "INT8 vs FP32",
        "max abs diff vs eager (FP32 / INT8)",
    ]
    return [
        "## Model latency per crop",
        "",
        "Milliseconds per crop (one call / batch), random weights, interleaved rounds. ONNX Runtime runs "
        "the node's `StarMapSession` (graph optimisation ALL, sequential, no spinning); PyTorch runs the "
        "same weights in eval mode under `inference_mode`.",
        "",
        *markdown_table(header, rows),
        "",
    ]


def roofline_section(roofline: dict) -> list[str]:
    peak, int8 = roofline["fp32_peak"], roofline.get("int8_peak")
    lines = [
        "## Roofline",
        "",
        f"- FP32 matmul peak: **{peak['peak_gflops']:.1f} GFLOP/s** ({peak['peak_source']}); per size: "
        + ", ".join(f"torch {n}: {fmt(s, 1)}" for n, s in peak["torch"].items())
        + "; "
        + ", ".join(f"numpy {n}: {fmt(s, 1)}" for n, s in peak["numpy"].items()),
    ]
    if int8:
        lines.append(
            f"- INT8 matmul peak: **{int8['peak_gops']:.1f} GOP/s** ({int8['peak_source']}): "
            f"{fmt(int8['gops'], 1)}"
        )
    rows = []
    for preset, model in roofline["models"].items():
        for key, row in model["rows"].items():
            backend, batch = key.rsplit("_b", 1)
            int8_share = f"{row['int8_peak_ratio'] * 100:.1f}%" if "int8_peak_ratio" in row else ""
            rows.append(
                [
                    preset,
                    f"{model['gflop_onnx']:.3f}",
                    batch,
                    BACKEND_NAMES[backend],
                    fmt(row["achieved_gflops"], 1),
                    f"{row['ratio'] * 100:.1f}%",
                    int8_share,
                ]
            )
    header = [
        "Preset",
        "GFLOP/crop (ONNX graph)",
        "Batch",
        "Backend",
        "achieved GFLOP/s",
        "of FP32 peak",
        "of INT8 peak",
    ]
    return lines + ["", *markdown_table(header, rows), ""]


def node_section(node: dict, floor: dict | None) -> list[str]:
    floor_ms = floor["latency_ms"]["median"] if floor and "latency_ms" in floor else None
    rows = []
    for preset, result in node.items():
        if "error" in result:
            rows.append([preset, "", "", "", "", result["error"], "", "", ""])
            continue
        for objects, block in result["blocks"].items():
            rows.append(
                [
                    preset,
                    objects,
                    block["frames"],
                    fmt(block["latency_ms"]),
                    f"{block['model_ms']:.2f}",
                    fmt(block["overhead_ms"]),
                    f"{block['overhead_share'] * 100:.1f}%",
                    "n/a" if floor_ms is None else f"{block['overhead_ms']['median'] - floor_ms:.2f}",
                    f"{result['peaks_per_crop']:.1f} (threshold {result['peak_threshold']:.3f})",
                ]
            )
    header = [
        "Preset",
        "Objects",
        "Frames",
        "latency ms",
        "model ms (node)",
        "overhead ms",
        "overhead / model",
        "overhead above the floor ms",
        "peaks per crop",
    ]
    if floor and "latency_ms" in floor:
        floor_line = (f"Floor: `bench.echo_node` (the same topics, QoS and executor, answering each image at "
                      f"once) takes {fmt(floor['latency_ms'])} ms per frame: rclpy and DDS alone.")
    else:
        floor_line = f"Floor: not measured ({(floor or {}).get('error', 'section not run')})."
    return [
        "## Node overhead (rclpy node over DDS, loopback)",
        "",
        "640x480 rgb8 image + box table in, `~/poses` out, one frame in flight; the node runs in its own "
        "process with the Fast DDS profile `config/fastdds_profile.xml`. Overhead = latency - the node's "
        "own model time (its /diagnostics).",
        "",
        floor_line,
        "",
        *markdown_table(header, rows),
        "",
    ]


def decode_section(decode: dict) -> list[str]:
    rows = []
    for preset, result in decode.items():
        for objects, stats in result["per_object_ms"].items():
            rows.append(
                [
                    preset,
                    result["grid"],
                    objects,
                    fmt(stats, 3),
                    f"{result['model_ms'][objects]:.2f}",
                    f"{result['share_of_model'][objects] * 100:.2f}%",
                    f"{result['keypoints_per_object']:.1f}",
                ]
            )
        parts = result["parts_ms"]
        rows.append(
            [
                preset,
                result["grid"],
                "1 (parts)",
                ", ".join(f"{label} {parts[k]['median']:.3f}" for k, label in PART_LABELS if k in parts),
                "",
                "",
                "",
            ]
        )
    header = [
        "Preset",
        "Grid",
        "Objects/frame",
        "ms per object",
        "model ms per crop (FP32, same batch)",
        "share",
        "keypoints per object",
    ]
    return [
        "## Decode + viewpoint solve + keypoint ids",
        "",
        "`StarMapPipeline.process_outputs` (peaks, lifting, pixels, template ids, similarity solve and its "
        "refinement (docs/solver.md), quaternion) on synthetic trained-like outputs, per object; the parts row "
        "gives the closed-form solve alone (depth_weight 1) beside the refined one.",
        "",
        *markdown_table(header, rows),
        "",
    ]


CROP_CASE_NAMES = {
    "affine": "affine (`cv2.warpAffine`)",
    "perspective": "perspective, pinhole (`cv2.warpPerspective`)",
    "perspective_plumb_bob": "perspective, plumb_bob (map + `cv2.remap`)",
}


def crop_section(crop: dict) -> list[str]:
    """The per-crop cost of the perspective-correct crop against the affine one (``bench.crop_cost`` rows)."""
    rows = [[r["image"], CROP_CASE_NAMES.get(r["case"], r["case"]), str(r["crop_size"]), str(r["boxes"]),
             fmt(r["per_crop_ms"], 3), f"{r['ratio_to_affine']:.2f}x"] for r in crop["rows"]]
    fov = {r["fov_deg"] for r in crop["rows"]}
    header = ["Image", "Crop", "Crop px", "Boxes/frame", "ms per crop", "vs affine"]
    return [
        "## Crop cost: perspective-correct vs affine",
        "",
        "Building each box's crop and warping it into the batch, as `StarMapPipeline.prepare_crops` does "
        f"(normalisation excluded), for a {', '.join(f'{f:g}' for f in sorted(fov))}-degree camera; the cases "
        "interleaved on the same random boxes (`bench.crop_cost`).",
        "",
        *markdown_table(header, rows),
        "",
    ]


def bag_section(bag: dict) -> list[str]:
    if "not_measured" in bag:
        return ["## Bag tools", "", f"not measured: {bag['not_measured']}", ""]
    rows = []
    for preset, result in bag["presets"].items():
        run, tune = result["run"], result["tune"]
        rows.append(
            [
                preset,
                result["frames"],
                f"{result['crops_per_frame']:.1f}",
                fmt(run["frames_per_s"], 1),
                fmt(run["model_bound_frames_per_s"], 1),
                f"{run['share_of_model_bound'] * 100:.0f}%",
                fmt(run["wall_s"]),
                fmt(tune["wall_s"]),
                fmt(tune["network_s"]),
                fmt(tune["sweep_s"]),
                fmt(tune["one_value_wall_s"]),
                f"{tune['ratio_to_one_run']:.2f}x",
            ]
        )
    header = [
        "Model",
        "Frames",
        "Crops/frame",
        "run frames/s",
        "model-bound frames/s",
        "run / bound",
        "run s",
        "tune (50 values) s",
        "tune network s",
        "tune sweep s",
        "tune (1 value) s",
        "tune 50 / run",
    ]
    return [
        "## Bag tools",
        "",
        "`starmap-bag run` and `tune --param peak_threshold=0.01:0.50:0.01` on a "
        "generated 640x480 bag (vision_msgs detections, ground truth).",
        "",
        *markdown_table(header, rows),
        "",
    ]


def presets_section(latency: dict, accuracy: dict) -> list[str]:
    rows = []
    for preset, result in latency.items():
        cells = []
        for batch in sorted(result["batches"]):
            per = result["batches"][batch]["per_crop_ms"]
            cells += [f"{per[b]['median']:.2f}" if b in per else "n/a" for b in ("ort_fp32", "ort_int8")]
        acc = accuracy.get("by_preset", {}).get(preset)
        acc_text = f"{acc['fp32']:.1%} / {acc['int8']:.1%}" if acc else accuracy.get("reason", "pending")
        rows.append([preset, f"{result['gflop_per_crop']:.2f}", *cells, acc_text])
    batches = sorted(next(iter(latency.values()))["batches"]) if latency else []
    header = [
        "Preset",
        "GFLOP/crop",
        *[f"{p} b{b} ms/crop" for b in batches for p in ("FP32", "INT8")],
        "Acc@pi/6 FP32 / INT8",
    ]
    return ["## Presets: speed and accuracy", "", *markdown_table(header, rows), ""]
