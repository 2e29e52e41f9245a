"""The accuracy/latency table the shipped model is chosen on (issue 15, point 6).

    python -m training.model_table --out reports/model_table \
        --model cpu_small=bench/reference/starmap_cpu_small.onnx:reports/ref_fp32,reports/ref_realmesh \
        --model lite0_128=runs/lite0_c1/model.onnx:reports/lite0_fp32,reports/lite0_realmesh \
        --reference cpu_small --max-cost 4

Each ``--model NAME=ONNX:REPORT[,REPORT...]`` names an ONNX model and the ``report.json`` folders that
``python -m training.evaluate`` wrote for it (several folders are merged by split: the procedural test / novel
report and the real-mesh one). The latency of every model is measured here, side by side in one process:
batch 1, FP32 or INT8 as the file is, ``--threads`` ONNX Runtime threads, ``--runs`` rounds in which each model
runs once on the same random crop in turn (interleaved, so a change of machine load hits every model alike);
the figure is the median milliseconds per crop. Accuracy: the depth solver's overall Acc@pi/6, Acc@pi/18 and
MedErr (degrees), symmetry-aware and plain, per split. The choice: the model with the best symmetry-aware test
Acc@pi/6 among those costing at most ``--max-cost`` times the reference per crop; a tie goes to the one with the best
mean symmetry-aware Acc@pi/6 over the held-out splits it was evaluated on. Written to ``--out``:
``model_table.md`` and ``model_table.json``.

``--baseline NAME=REPORT[,REPORT...]`` adds accuracy-only rows for a model the node does not run (the viewpoint
classifier of ``training.evaluate_classifier``, the paper's peer baseline: torch, not exported): its report's
single rotation key is read in place of "predicted/depth", it gets no ONNX latency and is never chosen.

``--flip-model NAME=ONNX:REPORT[,REPORT...]`` adds a row for an ONNX model run with the flip test (node parameter
``flip_test: true``; reports of ``training.evaluate --flip-test``): it is timed as the node runs it (the crop and
the mirrored crop, ``runtime.flip_test``) and shown beside the others, but not chosen: the choice is the node's
default configuration. Likewise a quantized model (its graph holds QuantizeLinear / QLinear / integer ops, as
``training.quantize`` writes) is timed and shown but not chosen: the choice is among FP32 models, batch 1, and the
chosen one ships with its INT8 sibling.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from starmap_ros.core.tables import markdown_table

KEY = "predicted/depth"
SPLITS = ("test", "realmesh", "novel", "realmesh_novel")


@dataclass(frozen=True)
class Candidate:
    """One row: name, ONNX path, report folders (each with report.json)."""

    name: str
    model: str
    reports: tuple[str, ...]
    flip: bool = False  # timed and evaluated with the flip test (runtime.flip_test)


QUANTIZED_OPS = frozenset({"QuantizeLinear", "DynamicQuantizeLinear", "QLinearConv", "QLinearMatMul", "ConvInteger",
                           "MatMulInteger"})


def is_quantized(path: str) -> bool:
    """True when the ONNX model at ``path`` holds quantized (INT8) operators."""
    import onnx

    return any(node.op_type in QUANTIZED_OPS for node in onnx.load(path, load_external_data=False).graph.node)


def parse_candidate(text: str, flip: bool = False) -> Candidate:
    """``NAME=ONNX:REPORT[,REPORT...]`` -> Candidate; ValueError naming the expected form."""
    name, _, rest = text.partition("=")
    model, _, reports = rest.partition(":")
    if not name or not model.endswith(".onnx") or not reports:
        option = "--flip-model" if flip else "--model"
        raise ValueError(f"{option} {text!r}: expected NAME=MODEL.onnx:REPORT_DIR[,REPORT_DIR...]")
    return Candidate(name, model, tuple(r for r in reports.split(",") if r), flip)


def parse_baseline(text: str) -> tuple[str, tuple[str, ...]]:
    """``NAME=REPORT[,REPORT...]`` -> (name, report folders); ValueError naming the expected form."""
    name, _, reports = text.partition("=")
    folders = tuple(r for r in reports.split(",") if r)
    if not name or not folders:
        raise ValueError(f"--baseline {text!r}: expected NAME=REPORT_DIR[,REPORT_DIR...]")
    return name, folders


def merged_splits(reports: tuple[str, ...]) -> dict[str, dict]:
    """Split name -> that split's report entry, from every folder's report.json (a later folder wins)."""
    splits: dict[str, dict] = {}
    for folder in reports:
        path = os.path.join(folder, "report.json")
        try:
            with open(path, encoding="utf-8") as f:
                splits.update(json.load(f).get("splits", {}))
        except FileNotFoundError:
            raise SystemExit(f"model_table: {path} does not exist; run python -m training.evaluate first") from None
    return splits


def split_figures(entry: dict) -> dict[str, float]:
    """Plain and symmetry-aware overall figures of one split's report entry (NaN where absent)."""
    out = {}
    for prefix, block in (("", "rotation"), ("sym_", "rotation_sym")):
        tables = entry.get(block, {})
        key = KEY if KEY in tables or len(tables) != 1 else next(iter(tables))  # a baseline's one key
        overall = tables.get(key, {}).get("overall", {})
        for metric in ("acc_pi6", "acc_pi18", "med_err_deg"):
            out[prefix + metric] = float(overall.get(metric, float("nan")))
    out["n"] = int(entry.get("n", 0))
    return out


def interleaved_latency_ms(models: dict[str, str], runs: int, threads: int,
                           flipped: frozenset[str] = frozenset()) -> dict[str, float]:
    """Name -> median ms per batch-1 crop, every model run once per round on the same random crop; the names in
    ``flipped`` run flip-tested (two model calls per crop)."""
    from starmap_ros.runtime.flip_test import with_flip_test
    from starmap_ros.runtime.session import StarMapSession

    sessions = {name: with_flip_test(StarMapSession(path, threads=threads), name in flipped)
                for name, path in models.items()}
    crops = {name: np.random.default_rng(0).standard_normal((1, 3, s.input_size, s.input_size)).astype(np.float32)
             for name, s in sessions.items()}
    times: dict[str, list[float]] = {name: [] for name in sessions}
    for round_index in range(runs + 2):
        for name, session in sessions.items():
            start = time.perf_counter()
            session.run(crops[name])
            if round_index >= 2:  # two warm-up rounds
                times[name].append(1000.0 * (time.perf_counter() - start))
    return {name: float(np.median(t)) for name, t in times.items()}


def _accuracy_key(row: dict) -> tuple[float, float]:
    """Symmetry-aware test Acc@pi/6, then (breaking a tie) its mean over every held-out split the row has."""
    accs = [f["sym_acc_pi6"] for f in row["splits"].values()]
    return row["splits"]["test"]["sym_acc_pi6"], sum(accs) / len(accs)


def choose(rows: list[dict], reference: str, max_cost: float) -> str | None:
    """The most accurate FP32 row (symmetry-aware test Acc@pi/6; on a tie, the mean over its held-out splits)
    costing at most ``max_cost`` x the reference (flip-test and INT8 rows are never chosen)."""
    ref_ms = next(r["ms_per_crop"] for r in rows if r["name"] == reference)
    eligible = [r for r in rows if r["ms_per_crop"] is not None and r["ms_per_crop"] <= max_cost * ref_ms
                and "test" in r["splits"] and not r.get("flip") and not r.get("int8")]
    if not eligible:
        return None
    return max(eligible, key=_accuracy_key)["name"]


def render(rows: list[dict], reference: str, max_cost: float, chosen: str | None, runs: int, threads: int) -> str:
    header = ["model", "ms/crop", "x ref"]
    for split in SPLITS:
        header += [f"{split} sym Acc@pi/6 (plain)", f"{split} sym MedErr (plain)"]
    header += ["test sym Acc@pi/18", "chosen"]
    body = []
    for r in rows:
        timed = r["ms_per_crop"] is not None
        label = (" (node flip_test: true)" if r.get("flip") else " (INT8 sibling, not chosen)" if r.get("int8")
                 else "" if timed else " (baseline, not for the node)")
        line = [r["name"] + label,
                f"{r['ms_per_crop']:.2f}" if timed else "-", f"{r['cost']:.2f}" if timed else "-"]
        for split in SPLITS:
            f = r["splits"].get(split)
            line += ["-", "-"] if f is None else [f"{f['sym_acc_pi6']:.3f} ({f['acc_pi6']:.3f})",
                                                  f"{f['sym_med_err_deg']:.1f} ({f['med_err_deg']:.1f})"]
        test = r["splits"].get("test")
        line += ["-" if test is None else f"{test['sym_acc_pi18']:.3f}", "yes" if r["name"] == chosen else ""]
        body.append(line)
    return "\n".join([
        "# Accuracy and latency of the candidate models", "",
        f"Latency: median of {runs} interleaved batch-1 runs per model, {threads} ONNX Runtime threads, this "
        f"machine; x ref = cost over `{reference}`. Accuracy: depth solver, overall; sym = symmetry-aware. "
        f"Chosen: best symmetry-aware test Acc@pi/6 among the FP32 models at most {max_cost:g}x the reference per "
        "crop (a tie goes to the best mean over the row's held-out splits).", "",
        *markdown_table(header, body), ""])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.model_table", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", action="append", required=True, help="NAME=MODEL.onnx:REPORT_DIR[,REPORT_DIR...]")
    p.add_argument("--baseline", action="append", default=[],
                   help="NAME=REPORT_DIR[,REPORT_DIR...]: an accuracy-only row (training.evaluate_classifier reports)")
    p.add_argument("--flip-model", action="append", default=[],
                   help="NAME=MODEL.onnx:REPORT_DIR[,REPORT_DIR...]: a row timed and evaluated with the flip test "
                        "(training.evaluate --flip-test reports); shown, never chosen")
    p.add_argument("--reference", required=True, help="NAME of the row the cost is relative to (today's model)")
    p.add_argument("--max-cost", type=float, default=4.0, help="largest allowed cost per crop over the reference")
    p.add_argument("--runs", type=int, default=200, help="interleaved timing rounds")
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime intra-op threads")
    p.add_argument("--out", required=True, help="folder for model_table.md and model_table.json")
    args = p.parse_args(argv)
    try:
        candidates = [parse_candidate(text) for text in args.model]
        candidates += [parse_candidate(text, flip=True) for text in args.flip_model]
        baselines = [parse_baseline(text) for text in args.baseline]
    except ValueError as error:
        print(f"model_table: {error}", file=sys.stderr)
        return 2
    if args.reference not in {c.name for c in candidates}:
        print(f"model_table: --reference {args.reference!r} is not one of the --model names", file=sys.stderr)
        return 2
    latency = interleaved_latency_ms({c.name: c.model for c in candidates}, args.runs, args.threads,
                                     frozenset(c.name for c in candidates if c.flip))
    rows = [{"name": c.name, "model": c.model, "flip": c.flip, "int8": is_quantized(c.model),
             "ms_per_crop": latency[c.name],
             "cost": latency[c.name] / latency[args.reference],
             "splits": {s: split_figures(e) for s, e in merged_splits(c.reports).items() if s in SPLITS}}
            for c in candidates]
    rows += [{"name": name, "model": None, "ms_per_crop": None, "cost": None,
              "splits": {s: split_figures(e) for s, e in merged_splits(reports).items() if s in SPLITS}}
             for name, reports in baselines]
    chosen = choose(rows, args.reference, args.max_cost)
    os.makedirs(args.out, exist_ok=True)
    result = {"rows": rows, "reference": args.reference, "max_cost": args.max_cost, "chosen": chosen,
              "runs": args.runs, "threads": args.threads}
    with open(os.path.join(args.out, "model_table.json"), "w", encoding="utf-8") as f:
        json.dump(result, f, indent=1)
    text = render(rows, args.reference, args.max_cost, chosen, args.runs, args.threads)
    with open(os.path.join(args.out, "model_table.md"), "w", encoding="utf-8") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
