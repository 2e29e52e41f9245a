"""A grid of temporal-filter settings on rendered sequences (``python -m training.filter_grid --out DIR``).

The sequences (``training.sequences``) are rendered and run through the pipeline once
(``training.filter_eval.process_sequences``); every (gain, velocity gain, follow angle) of the grid then refilters
the same raw estimates (``score_sequences``), so a grid of many settings costs little more than one
``filter_eval`` run. This is how ``core.so3_filter.FilterConfig``'s defaults are chosen: on the tuning seeds 0-2,
never on ``make filter-eval``'s held-out seeds 10-15 or the bags' seed 10.

Per setting: the jitter cut (unfiltered jitter median / filtered, ``core.metrics.frame_jitter``) per sequence
kind, the MedErr change (filtered minus unfiltered, degrees; an object without an output counts as error pi) per
kind and pooled, and the largest MedErr rise on any one sequence. Written to ``--out``: ``grid.md`` and ``grid.json``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
from pathlib import Path

from starmap_ros.core.so3_filter import FilterConfig
from starmap_ros.core.tables import markdown_table
from training.filter_eval import add_sequence_arguments, process_sequences, score_sequences, sequence_configs


def setting_figures(report: dict) -> dict:
    """The grid's figures of one ``score_sequences`` report: the jitter cut and the MedErr change (filtered minus
    unfiltered, degrees) per kind (``all_<kind>``) and pooled (``all``), and the largest MedErr rise on any one
    sequence (degrees)."""
    def cut(group: str) -> float:
        none, so3 = (report[group][s]["jitter_median_deg"] for s in ("none", "so3"))
        return none / so3 if so3 > 0 else math.inf

    def change(name: str) -> float:
        return report[name]["so3"]["med_err_deg"] - report[name]["none"]["med_err_deg"]

    groups = [name for name in report if name.startswith("all")]
    sequences = [name for name in report if not name.startswith("all")]
    return {"jitter_cut": {g: cut(g) for g in groups}, "med_err_change_deg": {g: change(g) for g in groups},
            "largest_rise_deg": max(change(n) for n in sequences),
            "med_err_deg": report["all"]["so3"]["med_err_deg"],
            "med_err_unfiltered_deg": report["all"]["none"]["med_err_deg"]}


def run_grid(processed, model_path, base: FilterConfig, gains, velocity_gains, follow_degs,
             min_confidence: float = 0.0) -> list[dict]:
    """One row per (gain, velocity gain, follow angle in degrees; 0 = off): the setting and its figures.
    ``base`` gives the other filter settings (gate, jump frames, timeouts)."""
    unfiltered = score_sequences(processed, model_path, base, min_confidence, settings=("none",))
    rows = []
    for gain, velocity_gain, follow_deg in itertools.product(gains, velocity_gains, follow_degs):
        config = FilterConfig(gain=gain, gate_angle=base.gate_angle, follow_angle=math.radians(follow_deg) or None,
                              velocity_gain=velocity_gain, jump_frames=base.jump_frames,
                              track_timeout=base.track_timeout, min_iou=base.min_iou)
        filtered = score_sequences(processed, model_path, config, min_confidence, settings=("so3",))
        report = {name: {**unfiltered[name], **filtered[name]} for name in unfiltered}
        rows.append({"gain": gain, "velocity_gain": velocity_gain, "follow_deg": follow_deg,
                     **setting_figures(report)})
    return rows


def is_default(row: dict) -> bool:
    default = FilterConfig()
    return (math.isclose(row["gain"], default.gain) and math.isclose(row["velocity_gain"], default.velocity_gain)
            and math.isclose(math.radians(row["follow_deg"]), default.follow_angle or 0.0))


def markdown(rows: list[dict], kinds: list[str], header: str) -> str:
    groups = [f"all_{k}" for k in sorted(kinds)]
    body = []
    for row in rows:
        body.append([f"{row['gain']:g}" + (" (default)" if is_default(row) else ""), f"{row['velocity_gain']:g}",
                     f"{row['follow_deg']:g}", *[f"{row['jitter_cut'][g]:.2f}x" for g in groups],
                     *[f"{row['med_err_change_deg'][g]:+.2f}" for g in [*groups, "all"]],
                     f"{row['largest_rise_deg']:+.2f}"])
    table = markdown_table(["gain", "velocity gain", "follow (deg)", *[f"jitter cut, {g[4:]}" for g in groups],
                            *[f"MedErr change, {g[4:]} (deg)" for g in groups], "MedErr change, pooled (deg)",
                            "largest rise on one sequence (deg)"], body)
    return "\n".join([header, "", *table, ""])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m training.filter_grid", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path, help="folder for grid.md and grid.json")
    add_sequence_arguments(p)
    p.add_argument("--gains", nargs="+", type=float, default=[0.2, 0.3, 0.4, 0.5],
                   help="filter gains per confidence-1 frame, each in (0, 1]")
    p.add_argument("--velocity-gains", nargs="+", type=float, default=[0.0, 0.02, 0.05, 0.1, 0.2],
                   help="angular-velocity gains, each in [0, 1) (0 = no velocity estimate)")
    p.add_argument("--follow-degs", nargs="+", type=float, default=[12.0, 20.0, 30.0, 45.0],
                   help="innovations (degrees) at which the gain reaches 1 (0 = off)")
    p.add_argument("--gate-deg", type=float, default=math.degrees(FilterConfig.gate_angle),
                   help="filter gate in degrees, the same for every setting")
    return p


def main(argv=None) -> int:
    from starmap_ros.runtime.package_files import resolve_model_path
    from starmap_ros.runtime.pipeline import StarMapPipeline
    from starmap_ros.runtime.session import StarMapSession

    args = build_parser().parse_args(argv)
    model_path = resolve_model_path(args.model)
    try:
        base = FilterConfig(gate_angle=math.radians(args.gate_deg))
        for gain, velocity_gain, follow_deg in itertools.product(args.gains, args.velocity_gains, args.follow_degs):
            FilterConfig(gain=gain, velocity_gain=velocity_gain, follow_angle=math.radians(follow_deg) or None)
        configs = sequence_configs(args)
    except ValueError as error:
        print(f"filter_grid: {error}", file=sys.stderr)
        return 2
    processed = process_sequences(StarMapPipeline(StarMapSession(model_path, threads=args.threads)), configs)
    rows = run_grid(processed, model_path, base, args.gains, args.velocity_gains, args.follow_degs,
                    args.min_confidence)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "grid.json").write_text(json.dumps({"model": str(model_path), "rows": rows}, indent=1) + "\n")
    header = (f"# Temporal filter settings on rendered sequences\n\nModel `{model_path}`; seeds {args.seeds}, "
              f"{args.frames} frames at {args.rate} Hz; orbit sweep {args.arc_deg} deg, turn {args.turn_deg} deg; "
              f"gate {args.gate_deg:g} deg. Jitter cut = unfiltered jitter median / filtered; MedErr in degrees, "
              f"an object without an output counts as error pi. Command: `python -m training.filter_grid "
              f"{' '.join(argv if argv is not None else sys.argv[1:])}`")
    text = markdown(rows, args.kinds, header)
    (args.out / "grid.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
