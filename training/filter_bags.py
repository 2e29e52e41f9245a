"""The temporal filter on demo bags, run and scored by the bag tools (``make filter-bags``; issue 17, point 5).

    python -m training.filter_bags --out reports/filter_bags --work data/filter_bags --seed 10

Two demo bags (``training.demo_bag``, with camera_info and ground truth on /gt/poses): ``orbit``, three still
objects and a camera sweeping --arc-deg degrees around them, and ``turn``, a still camera and one object turning
by --turn-deg degrees about the world up axis; --frames frames at --rate Hz of --width x --height px. The
settings are ``training.filter_eval``'s rendered sequences' (one object in the turn), so a bag holds the frames
of the sequence of its seed. Each bag goes through ``starmap-bag run`` twice, with the parameter file --params
copied with ``temporal_filter`` none, then so3, and ``use_camera_info: true`` (perspective crops from the
bag's CameraInfo, as filter_eval), and each run through ``starmap-bag eval``: the node's code path, refiner
and filter included. The runs' overall figures (MedErr, mean error and Acc@pi/6 with a missing estimate as error
pi, and the frame-to-frame jitter of ``core.metrics.frame_jitter``) go to ``filter_bags.md`` and ``filter_bags.json``
in --out; the bags, parameter files and runs stay in --work.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

from starmap_ros.bag.cli import main as starmap_bag
from starmap_ros.bag.params import default_params_path, write_tuned_params
from starmap_ros.bag.report import write_json
from starmap_ros.core.tables import markdown_table
from training.demo_bag import DemoConfig, write_demo_bag

SETTINGS = ("none", "so3")
# objects per bag: the orbit films three, the turn one (as training.sequences' turn sequence)
BAGS = {"orbit": 3, "turn": 1}
FIGURES = ("n", "n_failed", "med_err_deg", "acc_pi6", "jitter_median_deg", "jitter_mean_deg", "jitter_pairs")
FAILED_ERROR_DEG = 180.0  # a missing estimate, as MedErr counts it


def mean_error_deg(errors_deg: dict) -> float | None:
    """Mean rotation error in degrees over every category's objects of an eval.json ``errors_deg`` block (None:
    no estimate, counted as 180 deg); None when there are no objects. Beside the median because one object's
    40 frames give a median that a small smoothing of a varying bias can move either way."""
    values = [FAILED_ERROR_DEG if e is None else float(e) for errors in errors_deg.values() for e in errors]
    return sum(values) / len(values) if values else None


def bag_config(motion: str, args: argparse.Namespace) -> DemoConfig:
    """The demo bag of ``motion`` with the command line's frames, rate, size, sweep, turn and seed."""
    return DemoConfig(
        seconds=args.frames / args.rate,
        rate=args.rate,
        width=args.width,
        height=args.height,
        objects=BAGS[motion],
        arc_deg=args.arc_deg,
        seed=args.seed,
        motion=motion,
        turn_deg=args.turn_deg,
    )


def _tool(argv: list[str], commands: list[str]) -> None:
    """Run ``starmap-bag ARGV`` in this process (the same entry point as the command) and log its command line."""
    commands.append("starmap-bag " + shlex.join(argv))
    print(f"$ {commands[-1]}", flush=True)
    status = starmap_bag(argv)
    if status != 0:
        raise RuntimeError(f"`{commands[-1]}` exited with status {status}")


def run_and_score(bag: Path, work: Path, motion: str, setting: str, params: Path, args, commands: list[str]) -> dict:
    """``starmap-bag run`` of ``bag`` with ``params``, then ``starmap-bag eval``: the overall FIGURES and the
    model the run used."""
    out = work / f"{motion}_{setting}"
    run = [
        "run",
        str(bag),
        "--out",
        str(out),
        "--params",
        str(params),
        "--threads",
        str(args.threads),
        "--overwrite",
        "--quiet",
    ] + (["--model", args.model] if args.model else [])
    _tool(run, commands)
    _tool(["eval", str(out), "--gt", str(bag), "--no-plots"], commands)
    result = json.loads((out / "eval" / "eval.json").read_text(encoding="utf-8"))
    model = json.loads((out / "summary.json").read_text(encoding="utf-8"))["model"]["path"]
    return {**{k: result["all"][k] for k in FIGURES}, "mean_err_deg": mean_error_deg(result["errors_deg"]),
            "model": model}


def _number(value, digits: int) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def markdown(report: dict, header: str) -> str:
    """The bag x setting table (and the jitter cut none / so3 per bag) under ``header``."""
    rows = []
    for motion in BAGS:
        if motion not in report["bags"]:
            continue
        settings = report["bags"][motion]
        for setting in SETTINGS:
            m = settings[setting]
            acc = None if m["acc_pi6"] is None else 100.0 * m["acc_pi6"]
            rows.append(
                [
                    motion,
                    setting,
                    str(m["n"]),
                    str(m["n_failed"]),
                    _number(m["med_err_deg"], 1),
                    _number(m.get("mean_err_deg"), 1),
                    _number(acc, 1),
                    _number(m["jitter_median_deg"], 2),
                    _number(m["jitter_mean_deg"], 2),
                    str(m["jitter_pairs"]),
                ]
            )
        none, so3 = settings["none"]["jitter_median_deg"], settings["so3"]["jitter_median_deg"]
        cut = f"{none / so3:.2f}x" if none is not None and so3 else "-"
        rows.append([motion, "cut (none / so3)", "", "", "", "", "", cut, "", ""])
    table = markdown_table(
        [
            "bag",
            "temporal_filter",
            "objects",
            "failed",
            "MedErr (deg)",
            "mean error (deg)",
            "Acc@pi/6 (%)",
            "jitter median (deg)",
            "jitter mean (deg)",
            "pairs",
        ],
        rows,
    )
    return "\n".join([header, "", *table, ""])


def _shown(path) -> str:
    """``path`` relative to the working directory when it lies below it (reports read the same on any checkout)."""
    try:
        return str(Path(path).resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _header(args: argparse.Namespace, params: Path, model: str, command: str) -> str:
    """The report's title and the paragraph that says what was run and how the figures count."""
    params, model = _shown(params), _shown(model)
    return (
        f"# Temporal filter on demo bags\n\nModel `{model}`; seed {args.seed}; {args.frames} frames at "
        f"{args.rate:g} Hz, {args.width}x{args.height} px; orbit: {BAGS['orbit']} still objects, sweep "
        f"{args.arc_deg:g} deg; turn: {BAGS['turn']} object turning {args.turn_deg:g} deg, still camera. "
        f"Each bag through `starmap-bag run` with `{params}` and temporal_filter none / so3, use_camera_info "
        f"true, then `starmap-bag eval`. MedErr and Acc@pi/6 count an object without an estimate as error pi; "
        f"jitter = |angle between consecutive outputs - true change| (core.metrics.frame_jitter). Command: "
        f"`{command}`"
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.filter_bags", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path, help="folder for filter_bags.md and filter_bags.json")
    p.add_argument(
        "--work",
        type=Path,
        default=Path("data/filter_bags"),
        help="folder for the bags, parameter files and runs (replaced)",
    )
    p.add_argument("--bags", nargs="+", choices=tuple(BAGS), default=list(BAGS), help="which bags (default both)")
    p.add_argument("--seed", type=int, default=10, help="seed of both bags (filter-eval's held-out seeds: 10-15)")
    p.add_argument("--frames", type=int, default=40, help="frames per bag")
    p.add_argument("--rate", type=float, default=10.0, help="frame rate (Hz)")
    p.add_argument("--width", type=int, default=320, help="image width in pixels")
    p.add_argument("--height", type=int, default=240, help="image height in pixels")
    p.add_argument("--arc-deg", type=float, default=40.0, help="orbit: the camera's sweep in degrees")
    p.add_argument("--turn-deg", type=float, default=90.0, help="turn: the object's turn in degrees")
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        help="the node's parameter file to start from (default: the package's config/starmap.yaml)",
    )
    p.add_argument("--model", default="", help="ONNX model (default: the parameter file's model_path)")
    p.add_argument("--threads", type=int, default=1, help="ONNX Runtime threads of each run")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    params = args.params or default_params_path()
    if params is None:
        print("filter_bags: config/starmap.yaml not found: pass --params", file=sys.stderr)
        return 2
    try:
        configs = {motion: bag_config(motion, args) for motion in args.bags}
    except ValueError as error:
        print(f"filter_bags: {error}", file=sys.stderr)
        return 2
    args.work.mkdir(parents=True, exist_ok=True)
    files = {
        s: write_tuned_params(params, {"temporal_filter": s, "use_camera_info": True}, args.work / f"params_{s}.yaml")
        for s in SETTINGS
    }
    commands: list[str] = []
    report = {
        "bags": {},
        "commands": commands,
        "config": {
            "params": str(params),
            "seed": args.seed,
            "frames": args.frames,
            "rate_hz": args.rate,
            "size": [args.width, args.height],
            "arc_deg": args.arc_deg,
            "turn_deg": args.turn_deg,
        },
    }
    for motion, config in configs.items():
        bag = args.work / f"{motion}_bag"
        info = write_demo_bag(bag, "mcap", config, overwrite=True, progress=False)
        print(f"wrote {bag}: {info['frames']} frames, {info['objects']} detections ({info['categories']})")
        report["bags"][motion] = {
            s: run_and_score(bag, args.work, motion, s, files[s], args, commands) for s in SETTINGS
        }
        report["bags"][motion]["categories"] = info["categories"]
    command = "python -m training.filter_bags " + shlex.join(argv if argv is not None else sys.argv[1:])
    header = _header(args, params, report["bags"][args.bags[0]]["none"]["model"], command)
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(report, args.out / "filter_bags.json")
    text = markdown(json.loads((args.out / "filter_bags.json").read_text(encoding="utf-8")), header)
    (args.out / "filter_bags.md").write_text(text, encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
