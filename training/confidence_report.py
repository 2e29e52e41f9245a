"""The evaluation report's "Confidence" section: the held-out calibration figures of the model's confidence JSON.

``python -m training.calibrate`` stores its held-out metrics (per group: n, P(error < 30 deg), ECE, AUROC,
Acc@pi/6 against coverage and the reliability bins) in the confidence model's ``info``; the evaluation report
(``training.eval_report``) shows them as a table and draws one reliability diagram per group from the stored
bins, whenever the evaluated ONNX model has a ``<model stem>.confidence.json`` beside it. The calibration
command's own PNGs (``plot_reliability``: reliability diagram + Acc@pi/6 against coverage) are drawn here too.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from starmap_ros.core.confidence import DEFAULT_MAX_ERROR
from starmap_ros.core.tables import markdown_table
from training.calibrate import CalibrationData
from training.confidence_metrics import accuracy_at_coverage, auroc, expected_calibration_error, reliability_bins


def _f(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def confidence_model_info(model_path: str | None) -> dict[str, Any] | None:
    """The fit info (with ``path``) of the confidence JSON beside the model
    (``runtime.refine.confidence_model_path``), or None when there is none or it holds no metrics."""
    from starmap_ros.runtime.refine import confidence_model_path

    if not model_path or not str(model_path).endswith(".onnx"):
        return None
    path = confidence_model_path(model_path)
    if not path.is_file():
        return None
    info = json.loads(path.read_text(encoding="utf-8")).get("info", {})
    return {"path": str(path), **info} if isinstance(info.get("metrics"), dict) else None


def _groups(info: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(label, metrics) of "all" and each group, in the stored order."""
    return [(name.replace("group:", ""), m) for name, m in info["metrics"].items() if isinstance(m, dict)]


def confidence_error_words(kind: str | None) -> str:
    """How a card names the confidence's error: "symmetry" (training.confidence_data's default) or plain."""
    return "symmetry-aware orientation error" if kind == "symmetry" else "orientation error"


def confidence_lines(info: dict[str, Any] | None) -> list[str]:
    """Markdown lines of the section (empty without a confidence model)."""
    if not info:
        return []
    header = ["objects", "n", "fraction with error < 30 deg", "ECE", "AUROC", "Acc@pi/6 at 50 %", "at 80 %",
              "at 100 %", "rotation variance predicted / observed (rad^2, trace)"]
    rows = []
    for label, m in _groups(info):
        acc = m.get("acc_at_coverage", {})
        cov = m.get("covariance", {})
        traces = [sum(cov[k]) if k in cov else None for k in ("predicted_mean_diag_rad2", "observed_mean_sq_rad2")]
        rows.append([label, str(m["n"]), _f(m["positive_rate"]), _f(m["ece"]), _f(m["auroc"]),
                     _f(acc.get("0.5")), _f(acc.get("0.8")), _f(acc.get("1.0")), f"{_f(traces[0])} / {_f(traces[1])}"])
        if isinstance(loco := m.get("leave_one_category_out"), dict):
            acc = loco.get("acc_at_coverage", {})
            rows.append([f"{label}, each category's offset fitted without it", str(loco["n"]),
                         _f(loco["positive_rate"]), _f(loco["ece"]), _f(loco["auroc"]), _f(acc.get("0.5")),
                         _f(acc.get("0.8")), _f(acc.get("1.0")), "-"])
    return ["## Confidence", "",
            f"Orientation confidence `{info['path']}`: P({confidence_error_words(info.get('error'))} < 30 deg), "
            "logistic regression on "
            f"{info.get('n_train', '?')} objects, isotonic calibration and covariance on {info.get('n_calib', '?')}; "
            f"figures on its held-out objects (role `{info['metrics'].get('evaluated_on', '?')}`, one row per data "
            "split) "
            "(`make confidence`). ECE over 10 equal-count bins; Acc@pi/6 at x % coverage keeps the x % most "
            "confident objects. Reliability diagrams: `confidence_<objects>.png`."
            + unseen_offset_words(info), "",
            *markdown_table(header, rows), ""]


def unseen_offset_words(info: dict[str, Any]) -> str:
    """The sentence on the unseen-category offset of a fit that has one (else empty)."""
    if not info.get("n_unseen_fit"):
        return ""
    names = ", ".join(info.get("unseen_fit_categories", []))
    return (f" A category the network never trained on gets the logit offset fitted on {info['n_unseen_fit']} "
            f"held-out novel-category objects ({names}); since those are the novel rows' categories, the row "
            "\"each category's offset fitted without it\" is the honest figure for a category never seen at all.")


def write_confidence_plots(info: dict[str, Any] | None, out_dir: str) -> list[str]:
    """One reliability diagram PNG per group, drawn from the stored bins; returns the paths."""
    if not info:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for label, m in _groups(info):
        bins = m.get("reliability")
        if not bins:
            continue
        fig, ax = plt.subplots(figsize=(4.5, 4.5))
        ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfect calibration")
        ax.plot([b["mean_confidence"] for b in bins], [b["accuracy"] for b in bins], "o-", label="confidence")
        ax.set(xlim=(0, 1), ylim=(0, 1), xlabel="predicted P(error < 30 deg)", ylabel="observed fraction",
               title=f"{label}: ECE {m['ece']:.3f}, AUROC {m['auroc']:.3f} (n = {m['n']})")
        ax.legend(loc="upper left", fontsize=8)
        fig.tight_layout()
        path = os.path.join(out_dir, f"confidence_{label}.png")
        fig.savefig(path, dpi=100)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_reliability(path, probabilities, errors, max_error: float = DEFAULT_MAX_ERROR, bins: int = 10,
                     title: str = "") -> None:
    """PNG: reliability diagram (equal-count bins) with ECE, and Acc@max_error against coverage."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = np.asarray(errors) < max_error
    table = reliability_bins(probabilities, labels, bins)
    fig, (ax_rel, ax_cov) = plt.subplots(1, 2, figsize=(10, 4.5))
    ax_rel.plot([0, 1], [0, 1], "k--", lw=1, label="perfect calibration")
    ax_rel.plot([b["mean_confidence"] for b in table], [b["accuracy"] for b in table], "o-", label="model")
    ece = expected_calibration_error(probabilities, labels, bins)
    ax_rel.set(xlim=(0, 1), ylim=(0, 1), xlabel=f"predicted P(error < {math.degrees(max_error):.0f} deg)",
               ylabel="observed fraction", title=f"reliability (ECE {ece:.3f}, {bins} equal-count bins)")
    ax_rel.legend(loc="upper left")
    coverages = np.linspace(0.05, 1.0, 20)
    ax_cov.plot(coverages * 100, accuracy_at_coverage(probabilities, errors, coverages, max_error), "o-")
    ax_cov.set(xlabel="coverage (most confident %)", ylabel=f"Acc@{math.degrees(max_error):.0f} deg", ylim=(0, 1.02),
               title=f"AUROC {auroc(probabilities, labels):.3f}")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_groups(path, probabilities, held: CalibrationData, max_error: float, split: str) -> list[Path]:
    """The reliability PNG of all evaluated objects at ``path`` and one per group beside it
    (``<stem>_<group>.png``); returns the paths written."""
    path = Path(path)
    plot_reliability(path, probabilities, held.errors, max_error,
                     title=f"orientation confidence on {split} (n = {len(held.errors)})")
    paths = [path]
    for name in [] if held.group is None else sorted(set(held.group)):
        mask = held.group == name
        group_path = path.with_name(f"{path.stem}_{name}{path.suffix}")
        plot_reliability(group_path, probabilities[mask], held.errors[mask], max_error,
                         title=f"orientation confidence on {split}, group {name} (n = {int(mask.sum())})")
        paths.append(group_path)
    return paths
