"""Reports of the bag tools: Markdown tables, JSON, and PNG plots (matplotlib, Agg backend).

matplotlib is a train/dev extra, so it is imported only when a plot is drawn; without it ``ReportError``
says how to install it (or to pass --no-plots). Angles are shown in degrees, fractions as percentages.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from starmap_ros.core.tables import markdown_table


class ReportError(RuntimeError):
    """A report that cannot be written (e.g. matplotlib missing)."""


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    try:
        import matplotlib
    except ImportError as error:
        raise ReportError("plots need matplotlib, which is not installed: `pip install matplotlib` (it is in "
                          "the package's [dev] and [train] extras), or pass --no-plots") from error
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return _json_safe(value.item())
    return value


def write_json(data, path) -> Path:
    """Write ``data`` as indented JSON; NaN and inf become null."""
    path = Path(path)
    path.write_text(json.dumps(_json_safe(data), indent=2) + "\n", encoding="utf-8")
    return path


def _pct(value) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{100.0 * value:.1f}"


def _deg(value) -> str:
    return "-" if value is None or not np.isfinite(value) else f"{value:.1f}"


def _jitter(value) -> str:
    # two decimals: the filtered jitter is a fraction of a degree
    return "-" if value is None or not np.isfinite(value) else f"{value:.2f}"


METRICS_HEADER = ("category", "objects", "failed", "MedErr (deg)", "Acc@pi/6 (%)", "Acc@pi/18 (%)",
                  "up-axis MedErr (deg)", "jitter median (deg)", "MedErr w/o failures (deg)", "PCK@0.1 learned (%)",
                  "PCK@0.1 oracle (%)", "keypoints/object")


def metrics_table(result: dict) -> str:
    """The per-category Markdown table of an ``evaluate`` result (plus the pooled and mean rows)."""
    rows = []
    for name, b in list(result["categories"].items()) + [("**all**", result["all"])]:
        rows.append([name or "(no class)", b["n"], b["n_failed"], _deg(b["med_err_deg"]), _pct(b["acc_pi6"]),
                     _pct(b["acc_pi18"]), _deg(b.get("up_med_err_deg")), _jitter(b.get("jitter_median_deg")),
                     _deg(b["med_err_deg_paper"]), _pct(b["pck_learned"]), _pct(b["pck_oracle"]),
                     _deg(b["keypoints_per_object"])])
    m = result["mean"]
    rows.append(["**mean of categories**", "", "", _deg(m["med_err_deg"]), _pct(m["acc_pi6"]), _pct(m["acc_pi18"]),
                 "", "", "", _pct(m["pck_learned"]), _pct(m["pck_oracle"]), ""])
    return "\n".join(markdown_table(METRICS_HEADER, rows))


def eval_markdown(result: dict, title: str, context: list[str] | None = None) -> str:
    """The evaluation report as Markdown: context lines, the table, unmatched counts, conventions."""
    unmatched = result["unmatched"]
    parts = [f"# {title}", ""]
    parts += [f"- {line}" for line in (context or [])]
    parts += ["", metrics_table(result), "",
              f"Ground-truth objects: {unmatched['ground_truth_objects']}; without a prediction (frame "
              f"skipped or box not processed, counted as failures): "
              f"{unmatched['ground_truth_without_prediction']}; "
              f"predictions without ground truth: {unmatched['predictions_without_ground_truth']}.", "",
              "MedErr, Acc@pi/6 and Acc@pi/18 count an object without an orientation estimate as an error of "
              "pi; 'MedErr w/o failures' is the paper's variant that leaves them out. PCK@0.1: a visible "
              "ground-truth keypoint is correct when the prediction for it is closer than 0.1 x max(box h, "
              "w) pixels (learned: template identity; oracle: nearest prediction). Jitter: over consecutive "
              "ground-truth frames where the same object has an orientation in both, |angle between the two "
              "outputs - the true change| (its median; '-' without such pairs).", ""]
    return "\n".join(parts)


def plot_error_histogram(result: dict, path) -> Path:
    """Histogram of rotation errors in degrees per category (failures in the last bin at 180)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    bins = np.linspace(0, 180, 37)
    data, labels = [], []
    for name, errors in result["errors_deg"].items():
        data.append([180.0 if e is None else e for e in errors])
        labels.append(name or "(no class)")
    if data:
        ax.hist(data, bins=bins, stacked=True, label=labels)
    for bound, text in ((30.0, "pi/6"), (10.0, "pi/18")):
        ax.axvline(bound, color="k", linestyle="--", linewidth=0.8)
        ax.text(bound + 1, ax.get_ylim()[1] * 0.9, text, fontsize=8)
    ax.set_xlabel("rotation error (degrees; failures at 180)")
    ax.set_ylabel("objects")
    ax.set_title("Viewpoint error")
    if labels:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def plot_category_bars(result: dict, path) -> Path:
    """Per-category bars of Acc@pi/6, Acc@pi/18 and PCK@0.1 (learned), in percent."""
    plt = pyplot()
    names = list(result["categories"])
    keys = (("acc_pi6", "Acc@pi/6"), ("acc_pi18", "Acc@pi/18"), ("pck_learned", "PCK@0.1 learned"))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(names) + 2), 4))
    x = np.arange(len(names))
    for k, (key, label) in enumerate(keys):
        values = [100.0 * v if np.isfinite(v) else 0.0 for v in (result["categories"][n][key] for n in names)]
        ax.bar(x + (k - 1) * 0.27, values, width=0.27, label=label)
    ax.set_xticks(x, [n or "(no class)" for n in names], rotation=20)
    ax.set_ylim(0, 100)
    ax.set_ylabel("%")
    ax.set_title("Per-category accuracy")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def write_eval_report(result: dict, out_dir, title: str = "StarMap evaluation", context=None,
                      plots: bool = True) -> dict[str, Path]:
    """Write eval.md, eval.json and (with ``plots``) error_histogram.png and per_category.png into out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"json": write_json(result, out / "eval.json")}
    markdown = eval_markdown(result, title, context)
    if plots:
        files["histogram"] = plot_error_histogram(result, out / "error_histogram.png")
        files["bars"] = plot_category_bars(result, out / "per_category.png")
        markdown += ("\n![rotation errors](error_histogram.png)\n\n"
                     "![per-category accuracy](per_category.png)\n")
    (out / "eval.md").write_text(markdown, encoding="utf-8")
    files["markdown"] = out / "eval.md"
    return files


def plot_sweep(sweep: dict, param: str, path) -> Path:
    """Metric vs value of one swept parameter, the other parameters at their best values: the chosen metric,
    the accuracies and failure rate (fractions), and keypoints per object; the best value is marked."""
    plt = pyplot()
    best_values = sweep["best"]["values"]
    rows = [r for r in sweep["rows"]
            if all(r["values"][p] == v for p, v in best_values.items() if p != param)]
    rows.sort(key=lambda r: r["values"][param])
    x = [r["values"][param] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    panels = ((sweep["metric"],), ("acc_pi6", "acc_pi18", "pck_learned", "failure_rate"),
              ("keypoints_per_object",))
    for ax, keys in zip(axes, panels):
        for key in keys:
            ax.plot(x, [_nan(r["metrics"].get(key)) for r in rows], marker=".", label=key)
        ax.axvline(best_values[param], color="k", linestyle="--", linewidth=0.8)
        ax.set_xlabel(param)
        ax.legend(fontsize=8)
    axes[0].set_title(f"{sweep['metric']}: best {param} = {best_values[param]:g}")
    axes[1].set_title("fractions")
    axes[2].set_title("keypoints per object")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return Path(path)


def _nan(value) -> float:
    return float("nan") if value is None else float(value)


def tune_markdown(sweep: dict) -> str:
    """The sweep as Markdown: best values, cost, and the table of every combination."""
    params = list(sweep["params"])
    metric = sweep["metric"]
    lines = [f"# Decoder tuning on {sweep['bag']}", "",
             f"- metric: **{metric}** ({'higher' if sweep['higher_is_better'] else 'lower'} is better)",
             f"- best: {', '.join(f'{p} = {v:g}' for p, v in sweep['best']['values'].items())} "
             f"({metric} = {sweep['best']['metrics'][metric]:.4g})",
             f"- network pass: {sweep['timing']['network_s']:.2f} s for {sweep['timing']['crops']} crops; "
             f"{len(sweep['rows'])} decodes: {sweep['timing']['sweep_s']:.2f} s "
             f"({1e3 * sweep['timing']['decode_s_per_value']:.1f} ms per value)", ""]
    rows = []
    for row in sweep["rows"]:
        m = row["metrics"]
        mark = " **(best)**" if row["values"] == sweep["best"]["values"] else ""
        rows.append([*(f"{row['values'][p]:g}" for p in params), f"{m[metric]:.4g}{mark}", _pct(m["acc_pi6"]),
                     _pct(m["failure_rate"]), _deg(m["keypoints_per_object"])])
    lines += markdown_table([*params, metric, "Acc@pi/6", "failure rate", "keypoints/object"], rows)
    return "\n".join(lines) + "\n"
