"""``python -m bench.run``: the benchmark suite. Writes ``<out>/benchmarks.json`` and BENCHMARKS.md.

    python -m bench.run                 # full suite (~15 min on 2 cores): BENCHMARKS.md at the repo root
    python -m bench.run --quick         # seconds-long smoke run (CI): tiny preset, few repeats, <out> only

Sections (``--sections``): machine, model_latency, roofline, node_overhead, decode_cost, crop_cost,
bag_tools, generation, accuracy. All run in this one process, one after the other; inside a section the compared cases
are measured interleaved. A section that fails is recorded with its error (the others still run) and the
exit status is 1.
"""

from __future__ import annotations

import argparse
import datetime
import json
import shlex
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
SECTIONS = (
    "model_latency",
    "roofline",
    "node_overhead",
    "decode_cost",
    "crop_cost",
    "bag_tools",
    "generation",
    "accuracy",
)
MODEL_SECTIONS = ("model_latency", "roofline", "node_overhead", "decode_cost", "bag_tools")  # build bench.models
HEAVY_GFLOP = 5.0  # presets above this many GFLOP per crop get fewer repeats (the paper preset: ~27)


@dataclass(frozen=True)
class Plan:
    """How much of everything a run measures (see ``plan_for``)."""

    presets: tuple[str, ...]
    repeats: int
    threads: int
    matmul_sizes: tuple[int, ...]
    int8_matmul_size: int
    decode_repeats: int
    crop_sizes: tuple[tuple[int, int], ...]
    bag_frames: int
    bag_repeats: int
    generation_samples: int
    train_preset: str
    train_batch: int
    train_steps: int


def plan_for(args) -> Plan:
    """The quick plan (tiny preset, a few repeats) or the full one; ``--presets``/``--repeats`` override."""
    if args.quick:
        presets, repeats = ("tiny",), 3
        plan = dict(
            matmul_sizes=(256, 512),
            int8_matmul_size=512,
            decode_repeats=20,
            crop_sizes=((640, 480),),
            bag_frames=3,
            bag_repeats=1,
            generation_samples=2,
            train_preset="tiny",
            train_batch=2,
            train_steps=1,
        )
    else:
        presets, repeats = ("cpu_small", "lite0_128", "lite0_192", "lite0_224", "paper"), 20
        plan = dict(
            matmul_sizes=(1024, 2048, 3072),
            int8_matmul_size=2048,
            decode_repeats=200,
            crop_sizes=((640, 480), (1280, 720)),
            bag_frames=40,
            bag_repeats=3,
            generation_samples=32,
            train_preset="cpu_small",
            train_batch=16,
            train_steps=4,
        )
    if args.presets:
        presets = tuple(p.strip() for p in args.presets.split(",") if p.strip())
    return Plan(presets, args.repeats or repeats, args.threads, **plan)


def rounds(plan: Plan, gflop: float, batch: int) -> int:
    """Timed rounds of one latency-type case: all of ``repeats`` for light models, fewer for heavy ones and
    for batch 8 (each call does 8 crops of work)."""
    base = plan.repeats if batch == 1 else max(2, plan.repeats // 2)
    if gflop > HEAVY_GFLOP:
        base = max(3, plan.repeats // 4) if batch == 1 else max(3, plan.repeats // 6)
    return int(base)


def _section_model_latency(plan: Plan, state: dict, results: dict) -> None:
    from bench.model_latency import measure_model_latency

    out = {}
    for preset, model in state["models"].items():
        repeats = {b: rounds(plan, model.torch_gflop, b) for b in (1, 8)}
        out[preset] = measure_model_latency(model, plan.threads, repeats)
    results["model_latency"] = out


def _section_roofline(plan: Plan, state: dict, results: dict) -> None:
    from bench.roofline import fp32_matmul_peak, int8_matmul_peak, onnx_gflop, roofline_row

    peak = fp32_matmul_peak(plan.threads, plan.matmul_sizes, max(3, plan.repeats // 2))
    int8 = int8_matmul_peak(plan.threads, plan.int8_matmul_size, max(3, plan.repeats // 2))
    models = {}
    for preset, model in state["models"].items():
        gflop = onnx_gflop(model.fp32_path)
        rows = {}
        for batch, fig in results.get("model_latency", {}).get(preset, {}).get("batches", {}).items():
            for backend in ("ort_fp32", "ort_int8"):
                if backend in fig["per_crop_ms"]:
                    row = roofline_row(gflop, fig["per_crop_ms"][backend], peak["peak_gflops"])
                    if backend == "ort_int8":
                        row["int8_peak_ratio"] = row["achieved_gflops"]["median"] / int8["peak_gops"]
                    rows[f"{backend}_b{batch}"] = row
        models[preset] = {"gflop_onnx": gflop, "gflop_torch": model.torch_gflop, "rows": rows}
    results["roofline"] = {"fp32_peak": peak, "int8_peak": int8, "models": models}


def _section_node_overhead(plan: Plan, state: dict, results: dict) -> None:
    from bench.node_overhead import measure_node_overhead, measure_transport_floor

    try:
        results["transport_floor"] = measure_transport_floor(state["out"] / "node", plan.repeats,
                                                             state["domain_id"] + len(state["models"]))
    except Exception as error:
        results["transport_floor"] = {"error": f"{type(error).__name__}: {error}"}
        state["errors"].append(f"transport_floor: {error}")
    out = {}
    for i, (preset, model) in enumerate(state["models"].items()):
        frames = {n: rounds(plan, model.torch_gflop, n) for n in (1, 8)}
        try:
            out[preset] = measure_node_overhead(
                model.fp32_path, state["out"] / "node", plan.threads, frames, state["domain_id"] + i
            )
        except Exception as error:  # recorded per preset; the other presets still run
            out[preset] = {"error": f"{type(error).__name__}: {error}"}
            state["errors"].append(f"node_overhead/{preset}: {error}")
    results["node_overhead"] = out


def _section_decode_cost(plan: Plan, state: dict, results: dict) -> None:
    from bench.decode_cost import measure_decode_cost

    out = {}
    for preset, model in state["models"].items():
        result = measure_decode_cost(model.output_size, plan.decode_repeats)
        latency = results.get("model_latency", {}).get(preset, {}).get("batches", {})
        result["model_ms"] = {
            n: latency[n]["per_crop_ms"]["ort_fp32"]["median"] for n in (1, 8) if n in latency
        }
        result["share_of_model"] = {
            n: result["per_object_ms"][n]["median"] / ms for n, ms in result["model_ms"].items()
        }
        out[preset] = result
    results["decode_cost"] = out


def _section_crop_cost(plan: Plan, state: dict, results: dict) -> None:
    from bench.crop_cost import run

    results["crop_cost"] = {"rows": run(plan.crop_sizes, repeats=plan.repeats)}


def _section_bag_tools(plan: Plan, state: dict, results: dict) -> None:
    try:
        import starmap_ros.bag.run  # noqa: F401
        import starmap_ros.bag.tune  # noqa: F401
    except ImportError as error:
        results["bag_tools"] = {"not_measured": f"bag tools absent ({error})"}
        return
    from bench.bag_tools import measure_bag_tools

    out = {}
    for preset, model in state["models"].items():
        heavy = model.torch_gflop > HEAVY_GFLOP  # one pass of a heavy model is seconds per frame pair
        frames = max(4, plan.bag_frames // 4) if heavy else plan.bag_frames
        repeats = max(1, plan.bag_repeats - 1) if heavy else plan.bag_repeats
        out[preset] = measure_bag_tools(model.fp32_path, state["out"] / "bag", plan.threads, frames, repeats)
    results["bag_tools"] = {"presets": out}


def _section_generation(plan: Plan, state: dict, results: dict) -> None:
    from bench.generation import measure_generation, measure_step_comparison, measure_training_step

    cache = state["out"] / "synthetic"
    samples = max(plan.generation_samples, plan.train_batch)
    synthetic = measure_generation(cache, samples)
    step = measure_training_step(cache, plan.train_preset, plan.train_batch, plan.train_steps, plan.threads)
    # issue 13: the new step (channels_last, memmap cache, bf16 where the CPU has it) against today's, interleaved
    comparison = measure_step_comparison(cache, plan.train_preset, plan.train_batch, plan.train_steps, plan.threads)
    results["generation"] = {"synthetic": synthetic, "training_step": step, "training_step_comparison": comparison}


def _section_accuracy(plan: Plan, state: dict, results: dict) -> None:
    from bench.accuracy import measure_accuracy

    results["accuracy"] = measure_accuracy(state["accuracy_data"], plan.threads)


RUNNERS = {
    "model_latency": _section_model_latency,
    "roofline": _section_roofline,
    "node_overhead": _section_node_overhead,
    "decode_cost": _section_decode_cost,
    "crop_cost": _section_crop_cost,
    "bag_tools": _section_bag_tools,
    "generation": _section_generation,
    "accuracy": _section_accuracy,
}


def build_models(plan: Plan, folder: Path) -> dict:
    from bench.models import build_model

    return {preset: build_model(preset, folder) for preset in tqdm(plan.presets, desc="models", leave=False)}


def run_suite(args) -> tuple[dict, list[str]]:
    """Measure every requested section; returns the results dict and the section errors."""
    import torch

    plan = plan_for(args)
    torch.set_num_threads(plan.threads)
    started, start = datetime.datetime.now().isoformat(timespec="seconds"), time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from bench.machine import describe_machine

    results = {
        "mode": "quick" if args.quick else "full",
        "started": started,
        "command": "python -m bench.run " + shlex.join(sys.argv[1:])
        if sys.argv[1:]
        else "python -m bench.run",
        "plan": plan.__dict__,
        "machine": describe_machine(plan.threads),
    }
    wanted = [s for s in SECTIONS if s in set(args.sections.split(","))] if args.sections else list(SECTIONS)
    state = {"out": out, "domain_id": args.domain_id, "errors": [], "accuracy_data": args.accuracy_data}
    needs_models = any(s in wanted for s in MODEL_SECTIONS)
    state["models"] = build_models(plan, out / "models") if needs_models else {}
    for section in tqdm(wanted, desc="bench", unit="section"):
        section_start = time.perf_counter()
        try:
            RUNNERS[section](plan, state, results)
        except Exception as error:
            traceback.print_exc()
            state["errors"].append(f"{section}: {type(error).__name__}: {error}")
        tqdm.write(f"bench: {section} took {time.perf_counter() - section_start:.1f} s", file=sys.stderr)
    results["wall_s"] = time.perf_counter() - start
    results["errors"] = state["errors"]
    table = args.model_table or (None if args.quick else REPO / "reports" / "model_table" / "model_table.md")
    if table is not None and Path(table).is_file():
        results["model_table"] = {"path": str(table), "text": Path(table).read_text(encoding="utf-8")}
    elif args.model_table is not None:
        state["errors"].append(f"model_table: {args.model_table} does not exist (make model writes it)")
    return results, state["errors"]


def _json_default(value):
    if hasattr(value, "item"):
        return value.item()
    return str(value)


def write_outputs(results: dict, out: Path, markdown: Path) -> None:
    from bench.report import render_markdown
    from bench.targets import evaluate_targets

    results["targets"] = evaluate_targets(results)
    (out / "benchmarks.json").write_text(
        json.dumps(results, indent=1, default=_json_default) + "\n", encoding="utf-8"
    )
    # JSON turns the integer keys (batch sizes, object counts) into strings; render from that same form
    markdown.write_text(
        render_markdown(json.loads((out / "benchmarks.json").read_text(encoding="utf-8"))), encoding="utf-8"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m bench.run",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__,
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="seconds-long smoke run (tiny preset, few repeats); BENCHMARKS.md goes to --out",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=REPO / "bench_out",
        help="folder for benchmarks.json, the built models and scratch files (default bench_out/)",
    )
    parser.add_argument("--repeats", type=int, default=None,
                        help="timed rounds of the light cases (default 20, quick 3); heavy presets, batch 8 get fewer")
    parser.add_argument(
        "--threads",
        type=int,
        default=2,
        help="ONNX Runtime intra-op threads = torch.set_num_threads = the matmul peak's (default 2)",
    )
    parser.add_argument(
        "--presets",
        default=None,
        help="comma-separated model presets (default cpu_small,lite0_128,lite0_192,lite0_224,paper; quick: tiny)",
    )
    parser.add_argument("--sections", default=None, help=f"comma-separated subset of {','.join(SECTIONS)}")
    parser.add_argument("--domain-id", type=int, default=90,
                        help="ROS_DOMAIN_ID of the node-overhead run (one per preset from here; default 90)")
    parser.add_argument("--accuracy-data", type=Path, default=None,
                        help="data cache with test.jsonl for the INT8 vs FP32 accuracy of the shipped model")
    parser.add_argument("--model-table", type=Path, default=None,
                        help="model_table.md of the trained candidates (python -m training.model_table, run by "
                             "make model) to include as a section; default reports/model_table/model_table.md when "
                             "it exists (full mode)")
    parser.add_argument(
        "--markdown",
        type=Path,
        default=None,
        help="where to write the Markdown (default: BENCHMARKS.md at the repo root; quick: in --out)",
    )
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if args.repeats is not None and args.repeats < 1:
        raise SystemExit("--repeats must be >= 1")
    if args.threads < 1:
        raise SystemExit("--threads must be >= 1")
    results, errors = run_suite(args)
    markdown = args.markdown or (Path(args.out) / "BENCHMARKS.md" if args.quick else REPO / "BENCHMARKS.md")
    write_outputs(results, Path(args.out), markdown)
    print(f"wrote {Path(args.out) / 'benchmarks.json'} and {markdown} in {results['wall_s']:.0f} s")
    for error in errors:
        print(f"bench: section failed: {error}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
