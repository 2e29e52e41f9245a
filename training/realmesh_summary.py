"""Per-mesh figures of the real-mesh splits and their standard errors:
``python -m training.realmesh_summary --report reports/eval_realmesh --data data/eval_realmesh``.

A real-mesh split (``training.synthetic.realmesh``) holds many views of few meshes, so its objects are not
independent: views of one mesh share its shape. Beside the per-mesh figures (``core.metrics.rotation_metrics`` of
the evaluation's per-object errors, failures as error pi) this gives, per split and per category, Acc@pi/6 with
two standard errors: the binomial one over objects, sqrt(p (1 - p) / N), and the cluster-robust one over meshes,
sqrt(M / (M - 1)) * sqrt(sum_m n_m^2 (p_m - p)^2) / N (M meshes, n_m views and p_m accuracy of mesh m; undefined,
null, for one mesh), which is the honest one when meshes differ. Plain and symmetry-aware errors (the records'
``view_symmetry``), depth solver. Written to ``--report``: ``realmesh_meshes.md`` and ``realmesh_meshes.json``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from starmap_ros.core.metrics import rotation_metrics
from training.records import read_records

FIELDS = {"plain": "errors", "symmetry-aware": "sym_errors"}
KEY = "predicted/depth"
ACCURATE_RAD = np.pi / 6


def accuracy_errors(p_mesh: np.ndarray, n_mesh: np.ndarray) -> dict[str, float | None]:
    """Pooled accuracy of meshes with accuracies p_mesh (M,) over n_mesh (M,) views, its binomial and its
    cluster-robust (over meshes) standard errors; None where undefined (one mesh)."""
    total = float(n_mesh.sum())
    p = float((p_mesh * n_mesh).sum() / total)
    m = len(p_mesh)
    cluster = None if m < 2 else float(np.sqrt(m / (m - 1) * ((n_mesh * (p_mesh - p)) ** 2).sum()) / total)
    return {"acc_pi6": p, "se_objects": float(np.sqrt(p * (1 - p) / total)), "se_meshes": cluster,
            "meshes": m, "objects": int(total)}


def split_summary(objects: list[dict], model_of: dict[str, tuple[str, str]]) -> dict:
    """Per mesh, per category and overall figures of one split's objects (``model_of``: image path ->
    (model id, category))."""
    out: dict = {}
    for name, field in FIELDS.items():
        errors: dict[str, list[float]] = {}
        category: dict[str, str] = {}
        for o in objects:
            model_id, category[model_id] = model_of[o["image"]]
            value = o[field][KEY]
            errors.setdefault(model_id, []).append(np.nan if value is None else value)
        meshes = {mid: {"category": category[mid], **rotation_metrics(e)} for mid, e in sorted(errors.items())}
        groups: dict[str, list[str]] = {}
        for mid, row in meshes.items():
            groups.setdefault(row["category"], []).append(mid)
        groups = {**dict(sorted(groups.items())), "overall": list(meshes)}
        pooled = {g: accuracy_errors(np.array([meshes[i]["acc_pi6"] for i in ids]),
                                     np.array([meshes[i]["n"] for i in ids])) for g, ids in groups.items()}
        out[name] = {"meshes": meshes, "pooled": pooled}
    return out


def summarize_report(report_dir, data_dir) -> dict:
    """The summary of every real-mesh split in the report's objects.jsonl (records in ``data_dir``)."""
    by_split: dict[str, list[dict]] = {}
    for line in (Path(report_dir) / "objects.jsonl").read_text(encoding="utf-8").splitlines():
        o = json.loads(line)
        if o["split"].startswith("realmesh"):
            by_split.setdefault(o["split"], []).append(o)
    if not by_split:
        raise SystemExit(f"{report_dir}/objects.jsonl has no realmesh split; evaluate with --split realmesh")
    result = {}
    for split, objects in by_split.items():
        records = read_records(str(Path(data_dir) / f"{split}.jsonl"))
        model_of = {r.image_path: (r.extra["model_id"], r.category) for r in records}
        result[split] = split_summary(objects, model_of)
    return result


def _se(value) -> str:
    return "-" if value is None else f"{value:.3f}"


def markdown(summary: dict) -> str:
    lines = ["# Real-mesh splits per mesh (depth solver)", ""]
    for split, by_metric in summary.items():
        for metric, table in by_metric.items():
            lines += [f"## `{split}`, {metric} error", "", "| mesh | category | n | Acc@pi/6 | Acc@pi/18 | MedErr |",
                      "|---|---|---|---|---|---|"]
            lines += [f"| {mid} | {r['category']} | {r['n']} | {r['acc_pi6']:.3f} | {r['acc_pi18']:.3f} | "
                      f"{r['med_err_deg']:.1f} |" for mid, r in table["meshes"].items()]
            lines += ["", "| group | meshes | objects | Acc@pi/6 | SE (objects) | SE (meshes) |",
                      "|---|---|---|---|---|---|"]
            lines += [f"| {g} | {p['meshes']} | {p['objects']} | {p['acc_pi6']:.3f} | {_se(p['se_objects'])} | "
                      f"{_se(p['se_meshes'])} |" for g, p in table["pooled"].items()]
            lines.append("")
    return "\n".join(lines)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m training.realmesh_summary", description=__doc__.split("\n\n")[0])
    parser.add_argument("--report", required=True, help="evaluation report folder (objects.jsonl)")
    parser.add_argument("--data", required=True, help="the evaluated cache (realmesh*.jsonl records)")
    args = parser.parse_args(argv)
    summary = summarize_report(args.report, args.data)
    (Path(args.report) / "realmesh_meshes.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    (Path(args.report) / "realmesh_meshes.md").write_text(markdown(summary), encoding="utf-8")
    print(markdown(summary))
    return summary


if __name__ == "__main__":
    main()
