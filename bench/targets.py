"""The issue's speed targets, each a ratio from the same run, with PASS / MISS, by how much, and a note with
the figures that explain it.

A target row: {"target", "scope", "measured", "limit", "sense" (">=" or "<="), "unit" ("x", "%" or
"points"), "status" ("PASS", "MISS", "PENDING", "NOT MEASURED"), "margin" (text), "note"}.
"""

from __future__ import annotations

ORT_VS_TORCH = 1.3
INT8_VS_FP32 = 2.5
INT8_ACCURACY_POINTS = 2.0
ROOFLINE_SHARE = 0.70
NODE_OVERHEAD = {1: 0.10, 8: 0.05}
DECODE_SHARE = 0.02
TUNE_RATIO = 1.5


def margin_text(measured: float, limit: float, sense: str) -> str:
    """How far a figure is from its limit, as a factor: "2.10x the minimum", "35% short (needs 1.54x)"..."""
    if sense == ">=":
        if measured >= limit:
            return f"{measured / limit:.2f}x the minimum"
        factor = limit / measured if measured > 0 else float("inf")
        return f"{(1 - measured / limit) * 100:.0f}% short (needs {factor:.2f}x)"
    if not limit:
        return "at the maximum" if measured <= limit else "over the maximum"
    factor = measured / limit
    return f"at {factor:.2f}x the maximum" if measured <= limit else f"{factor:.2f}x the maximum"


def _row(target: str, scope: str, measured, limit: float, sense: str, unit: str, note: str = "") -> dict:
    row = {"target": target, "scope": scope, "measured": measured, "limit": limit, "sense": sense,
           "unit": unit, "note": note}
    if measured is None:
        row.update(status="NOT MEASURED", margin="")
    else:
        ok = measured >= limit if sense == ">=" else measured <= limit
        row.update(status="PASS" if ok else "MISS", margin=margin_text(measured, limit, sense))
    return row


def pending(target: str, scope: str, reason: str) -> dict:
    return {"target": target, "scope": scope, "measured": None, "limit": None, "sense": "", "unit": "",
            "status": "PENDING", "margin": "", "note": reason}


def _ms(per_crop: dict, backend: str) -> str:
    return f"{per_crop[backend]['median']:.2f} ms" if backend in per_crop else "n/a"


def _latency_rows(latency: dict) -> list[dict]:
    rows = []
    for preset, result in latency.items():
        for batch, figures in result["batches"].items():
            ratios, per = figures["ratios"], figures["per_crop_ms"]
            scope = f"{preset}, batch {batch}"
            rows.append(_row("ORT FP32 >= 1.3x faster than PyTorch eager", scope,
                             ratios["ort_fp32_speedup_vs_torch"], ORT_VS_TORCH, ">=", "x",
                             f"eager {_ms(per, 'torch_eager')}, FP32 {_ms(per, 'ort_fp32')} per crop"))
            if "int8_speedup_vs_fp32" in ratios:
                rows.append(_row("INT8 >= 2.5x faster than FP32", scope, ratios["int8_speedup_vs_fp32"],
                                 INT8_VS_FP32, ">=", "x",
                                 f"FP32 {_ms(per, 'ort_fp32')}, INT8 {_ms(per, 'ort_int8')} per crop"))
    return rows


def _accuracy_rows(accuracy: dict) -> list[dict]:
    target = "INT8 Acc@pi/6 within 2 points of FP32"
    if accuracy.get("status") != "measured":
        return [pending(target, "shipped model", accuracy.get("reason", "pending trained model"))]
    return [_row(target, accuracy["scope"], abs(accuracy["acc_pi6_drop_points"]), INT8_ACCURACY_POINTS, "<=",
                 "points", f"FP32 {accuracy['fp32_acc_pi6']:.1%}, INT8 {accuracy['int8_acc_pi6']:.1%}")]


def _roofline_rows(roofline: dict) -> list[dict]:
    rows = []
    for preset, model in roofline.get("models", {}).items():
        for key, row in model["rows"].items():
            backend, batch = key.rsplit("_b", 1)
            if backend == "ort_fp32":
                note = f"{row['achieved_gflops']['median']:.1f} of {row['peak']:.1f} GFLOP/s"
                rows.append(_row("FP32 model >= 70% of the measured matmul peak", f"{preset}, batch {batch}",
                                 row["ratio"], ROOFLINE_SHARE, ">=", "%", note))
    return rows


def _node_rows(node: dict, floor: dict | None) -> list[dict]:
    floor_ms = floor["latency_ms"]["median"] if floor and "latency_ms" in floor else None
    rows = []
    for preset, result in node.items():
        for objects, limit in NODE_OVERHEAD.items():
            target, scope = f"node overhead <= {limit:.0%} of model time", f"{preset}, {objects} object(s)"
            block = result.get("blocks", {}).get(str(objects), result.get("blocks", {}).get(objects))
            if block is None:
                rows.append(_row(target, scope, None, limit, "<=", "%", result.get("error", "not run")))
                continue
            note = f"overhead {block['overhead_ms']['median']:.2f} ms on {block['model_ms']:.2f} ms of model"
            if floor_ms is not None:
                note += f"; rclpy + DDS floor {floor_ms:.2f} ms = {floor_ms / block['model_ms']:.0%} of it"
            rows.append(_row(target, scope, block["overhead_share"], limit, "<=", "%", note))
    return rows


def _decode_rows(decode: dict) -> list[dict]:
    rows = []
    for preset, result in decode.items():
        parts = ", ".join(f"{k} {result['parts_ms'][k]['median'] * 1e3:.0f} us"
                          for k in ("decode", "ids", "solve", "solve_closed_form") if k in result["parts_ms"])
        for objects, share in result["share_of_model"].items():
            per_object = result["per_object_ms"][objects]["median"] * 1e3
            rows.append(_row("decode + solve + ids <= 2% of model time per object",
                             f"{preset}, frames of {objects} object(s)", share, DECODE_SHARE, "<=", "%",
                             f"{per_object:.0f} us per object (one object: {parts})"))
    return rows


def _tune_rows(bag: dict) -> list[dict]:
    target = "tune over 50 values <= 1.5x one pass"
    if "not_measured" in bag:
        return [_row(target, "starmap-bag", None, TUNE_RATIO, "<=", "x", bag["not_measured"])]
    rows = []
    for preset, result in bag["presets"].items():
        tune, run = result["tune"], result["run"]
        sweep = tune["sweep_s"]["median"]
        note = (f"run {run['wall_s']['median']:.2f} s; tune: network {tune['network_s']['median']:.2f} s + "
                f"sweep {sweep:.2f} s ({sweep / 50 * 1e3:.0f} ms per value)")
        rows.append(_row(target, f"starmap-bag, {preset}, {result['frames']} frames",
                         tune["ratio_to_one_run"], TUNE_RATIO, "<=", "x", note))
    return rows


def evaluate_targets(results: dict) -> list[dict]:
    """All target rows of a results dict (sections that did not run are left out)."""
    rows = _latency_rows(results.get("model_latency", {}))
    rows += _accuracy_rows(results.get("accuracy", {}))
    rows += _roofline_rows(results.get("roofline", {}))
    rows += _node_rows(results.get("node_overhead", {}), results.get("transport_floor"))
    rows += _decode_rows(results.get("decode_cost", {}))
    if "bag_tools" in results:
        rows += _tune_rows(results["bag_tools"])
    return rows
