"""Write an evaluation (``training.evaluate``) as Markdown tables, JSON and PNG plots.

Angles in the tables are degrees (MedErr) and fractions (Acc@pi/6, Acc@pi/18, PCK). "overall" pools all
objects of the split; "mean" averages the per-category figures (the paper's convention for its mean column).
Failures (no solution) count as error pi in MedErr and Acc; "MedErr (paper)" leaves them out.
"""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np

from starmap_ros.core.tables import markdown_table
from starmap_ros.core.viewpoint import METHODS
from training.confidence_report import confidence_lines, confidence_model_info, write_confidence_plots

VARIANT_LABELS = {
    "predicted": "predicted (no GT)",
    "gt_starmap": "GT starmap",
    "gt_starmap_canview": "GT starmap + canview",
    "gt_starmap_depth": "GT starmap + depth",
    "gt_all": "GT starmap + canview + depth",
}
SOLVER_LABELS = {"depth": "depth (similarity)", "pnp": "weak-perspective PnP"}

# Report headings of the splits (training.synthetic.realmesh: renders of held-out real meshes).
SPLIT_LABELS = {"novel": " (novel categories, Table 5)", "realmesh": " (held-out real meshes, seen categories)",
                "realmesh_novel": " (real meshes of novel categories)"}


def _json_safe(value: Any) -> Any:
    """NaN and infinities become null so the file is strict JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _f(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def pck_table_lines(split: dict[str, Any], alpha: float) -> list[str]:
    learned, oracle = split["pck"]["learned"], split["pck"]["oracle"]
    names = [c for c in split["categories"]] + ["mean"]
    rows = [[name, _f(learned.get(name)), _f(oracle.get(name))] for name in names]
    return markdown_table(["category", f"PCK@{alpha} learned ids", f"PCK@{alpha} oracle ids"], rows)


def _rotation_cells(m: dict[str, float]) -> list[str]:
    return [_f(m["med_err_deg"], 1), _f(m["acc_pi6"]), _f(m["acc_pi18"]), _f(m["med_err_deg_paper"], 1)]


def rotation_table_lines(split: dict[str, Any], variant: str = "predicted") -> list[str]:
    header = ["category", "n", "failed"]
    for method in METHODS:
        label = SOLVER_LABELS[method]
        header += [f"{label} MedErr", "Acc@pi/6", "Acc@pi/18", "MedErr (paper)"]
    rows = []
    for name in [*split["categories"], "mean", "overall"]:
        first = split["rotation"][f"{variant}/{METHODS[0]}"].get(name)
        if first is None:
            continue
        n = str(first.get("n", "")) if name != "mean" else ""
        failed = "/".join(str(split["rotation"][f"{variant}/{m}"][name].get("n_failed", "")) for m in METHODS)
        cells = [name, n, failed if name != "mean" else ""]
        for method in METHODS:
            cells += _rotation_cells(split["rotation"][f"{variant}/{method}"][name])
        rows.append(cells)
    return markdown_table(header, rows)


def symmetry_table_lines(split: dict[str, Any]) -> list[str]:
    """Plain and symmetry-aware rotation figures side by side (depth solver, predicted channels)."""
    if "rotation_sym" not in split:  # reports written before symmetry-aware errors
        return []
    plain, aware = split["rotation"]["predicted/depth"], split["rotation_sym"]["predicted/depth"]
    header = ["category", "n", "MedErr", "Acc@pi/6", "Acc@pi/18", "sym. MedErr", "sym. Acc@pi/6", "sym. Acc@pi/18"]
    rows = []
    for name in [*split["categories"], "mean", "overall"]:
        if name not in plain:
            continue
        p, s = plain[name], aware[name]
        rows.append([name, str(p.get("n", "")) if name != "mean" else "", _f(p["med_err_deg"], 1), _f(p["acc_pi6"]),
                     _f(p["acc_pi18"]), _f(s["med_err_deg"], 1), _f(s["acc_pi6"]), _f(s["acc_pi18"])])
    return ["### Table 2b: plain and symmetry-aware errors (depth solver)", "",
            "Symmetry-aware: the error to the nearest equivalent of the ground truth under the view's symmetry "
            "(for continuous symmetry the angle between up axes); plain: the paper's protocol.", "",
            *markdown_table(header, rows), ""]


def ablation_table_lines(split: dict[str, Any]) -> list[str]:
    header = ["channels from ground truth"]
    for method in METHODS:
        header += [f"{SOLVER_LABELS[method]} MedErr", "Acc@pi/6", "Acc@pi/18", "MedErr (paper)"]
    rows = []
    for variant, label in VARIANT_LABELS.items():
        cells = [label]
        for method in METHODS:
            cells += _rotation_cells(split["rotation"][f"{variant}/{method}"]["overall"])
        rows.append(cells)
    return markdown_table(header, rows)


def channel_table_lines(split: dict[str, Any]) -> list[str]:
    """Canview / depth errors at the ground-truth keypoint cells (absent in reports written before them)."""
    channels = split.get("channels")
    if not channels:
        return []
    header = ["channel", "cells", "RMSE", "ground-truth std", "correlation"]
    rows = [[name, str(m["n"]), _f(m["rmse"]), _f(m["gt_std"]), _f(m["correlation"])] for name, m in channels.items()]
    return ["### Regressed channels at the ground-truth keypoints", "",
            "Canview in object units (largest side 1), depth in crop-side units; an RMSE near the ground-truth "
            "std (correlation near 0) means that channel is not learned.", "", *markdown_table(header, rows), ""]


def perspective_table_lines(split: dict[str, Any], config: dict[str, Any]) -> list[str]:
    """The crops cut and the depth solver's metrics by off-axis angle (absent without calibrated cameras)."""
    crops, off_axis = split.get("crops", {}), split.get("off_axis")
    if not off_axis:
        return []
    header = ["off-axis angle (deg)", "n", "failed", "MedErr", "Acc@pi/6", "Acc@pi/18", "MedErr (paper)"]
    rows = [[name, str(m["n"]), str(m["n_failed"]), *_rotation_cells(m)] for name, m in off_axis.items()]
    return ["### Viewpoint by off-axis angle (predicted, depth solver)", "",
            f"Crop mode `{config.get('crop', 'record')}`: {crops.get('perspective', 0)} perspective and "
            f"{crops.get('affine', 0)} affine crops; errors in the real camera's optical frame; off-axis = angle "
            "between the optical axis and the box-centre ray.", "", *markdown_table(header, rows), ""]


def _solver_words(config: dict[str, Any]) -> str:
    """How the depth solver ran (reports written before its refinement have no setting: the closed-form fit)."""
    weight, max_deg = config.get("depth_weight", 1.0), config.get("refine_max_deg", 0.0)
    if weight >= 1.0 or max_deg <= 0.0:
        return "depth solver: the closed-form similarity fit"
    return (f"depth solver: closed-form fit refined with depth weight {weight:g} within {max_deg:g} deg "
            "(docs/solver.md)")


def markdown(report: dict[str, Any]) -> str:
    config = report["config"]
    lines = [
        f"# StarMap evaluation: `{report['model']}`",
        "",
        f"Data `{report['data']}`, templates from {report['templates']}; input {report['input_size']} px, "
        f"output {report['output_size']} cells; peak threshold {config['threshold']}, flip test "
        f"{'on' if config['flip_test'] else 'off'}; {_solver_words(config)}. MedErr in degrees; failures count "
        "as error pi, "
        "MedErr (paper) leaves them out; 'failed' = objects without a solution (depth/PnP).",
        "",
    ]
    if "latency" in report:
        lat = report["latency"]
        lines += [
            f"Inference latency (batch {lat['batch_size']}, {lat['threads']} threads, {lat['runs']} runs): "
            f"median {lat['median_ms']:.2f} ms, mean {lat['mean_ms']:.2f} ms.",
            "",
        ]
    for name, split in report["splits"].items():
        novel = SPLIT_LABELS.get(name, "")
        lines += [
            f"## Split `{name}`{novel}: {split['n']} objects, {split['seconds']:.1f} s",
            "",
            f"### Table 1: keypoints, PCK@{config['alpha']}",
            "",
            *pck_table_lines(split, config["alpha"]),
            "",
            "### Table 2: viewpoint",
            "",
            *rotation_table_lines(split),
            "",
            *symmetry_table_lines(split),
            "### Table 4: ablation with ground-truth channels (all objects)",
            "",
            *ablation_table_lines(split),
            "",
            *channel_table_lines(split),
            *perspective_table_lines(split, config),
        ]
    lines += confidence_lines(confidence_model_info(report.get("model")))
    return "\n".join(lines)


def write_plots(report: dict[str, Any], objects_by_split: dict[str, list[dict]], out_dir: str) -> list[str]:
    """Per split: the rotation-error CDF of each solver and ablation, and Acc@pi/6 per category."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name, objects in objects_by_split.items():
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        for key in ("predicted/depth", "predicted/pnp", "gt_starmap/depth", "gt_all/depth"):
            errs = np.array(
                [np.pi if o["errors"][key] is None else o["errors"][key] for o in objects if o["viewpoint_valid"]]
            )
            if errs.size:
                axes[0].plot(np.degrees(np.sort(errs)), np.arange(1, errs.size + 1) / errs.size, label=key)
        axes[0].axvline(30, color="gray", lw=0.5)
        axes[0].set(
            xlabel="rotation error (deg)", ylabel="fraction of objects", xlim=(0, 180), title=f"{name}: error CDF"
        )
        axes[0].legend(fontsize=8)
        split = report["splits"][name]
        cats = split["categories"]
        x = np.arange(len(cats))
        for i, method in enumerate(METHODS):
            acc = [split["rotation"][f"predicted/{method}"][c]["acc_pi6"] for c in cats]
            axes[1].bar(x + 0.4 * i, acc, 0.4, label=SOLVER_LABELS[method])
        axes[1].set_xticks(x + 0.2, cats, rotation=45, ha="right", fontsize=8)
        axes[1].set(ylabel="Acc@pi/6", ylim=(0, 1), title=f"{name}: Acc@pi/6 per category")
        axes[1].legend(fontsize=8)
        fig.tight_layout()
        path = os.path.join(out_dir, f"rotation_{name}.png")
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def write_report_files(report: dict[str, Any], objects_by_split: dict[str, list[dict]], out_dir: str,
                       markdown_text: str) -> dict[str, Any]:
    """Write report.json (strict JSON: NaN as null), report.md (``markdown_text``) and objects.jsonl (one line per
    object with its split) into ``out_dir``; returns their paths."""
    os.makedirs(out_dir, exist_ok=True)
    files = {
        "json": os.path.join(out_dir, "report.json"),
        "markdown": os.path.join(out_dir, "report.md"),
        "objects": os.path.join(out_dir, "objects.jsonl"),
    }
    with open(files["json"], "w", encoding="utf-8") as f:
        json.dump(_json_safe(report), f, indent=1)
    with open(files["markdown"], "w", encoding="utf-8") as f:
        f.write(markdown_text)
    with open(files["objects"], "w", encoding="utf-8") as f:
        for split, objects in objects_by_split.items():
            for o in objects:
                f.write(json.dumps(_json_safe({"split": split, **o})) + "\n")
    return files


def write_report(report: dict[str, Any], objects_by_split: dict[str, list[dict]], out_dir: str) -> dict[str, Any]:
    """Write report.json, report.md, objects.jsonl and the plots into ``out_dir``; returns their paths."""
    files = write_report_files(report, objects_by_split, out_dir, markdown(report))
    files["plots"] = write_plots(report, objects_by_split, out_dir)
    files["plots"] += write_confidence_plots(confidence_model_info(report.get("model")), out_dir)
    return files
