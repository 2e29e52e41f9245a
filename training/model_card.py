"""Write the shipped model's card from the files the pipeline produced, so every number in it has a source.

``python -m training.model_card --run runs/cpu_small --model starmap_ros/models/starmap_default.onnx
--fp32-report reports/cpu_small_fp32 --int8-report reports/cpu_small_int8 --out starmap_ros/models/MODEL_CARD.md``

Sources: the run directory (``config.json``: preset, loss, optimiser and the exact training command;
``summary.json``: steps and wall time; ``train_log.csv``), the data cache's ``manifest.json`` (generator
configuration and split sizes), and the ``report.md`` / ``report.json`` that ``python -m training.evaluate``
wrote for the FP32 and INT8 models (tables and latency). Nothing in the card is typed in by hand. A run
started with ``--init-from`` (fine-tuning) is listed after the runs it descends from, with the total wall time.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
from typing import Any

AIM = {"acc_pi6": 0.85, "med_err_deg": 10.0}


def _load_json(path: str) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise SystemExit(f"model_card: {path} does not exist; run the step that writes it first") from None


def _sha256(path: str) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _report_body(report_dir: str) -> str:
    """report.md without its title line, headings demoted one level to nest under the card's sections."""
    with open(os.path.join(report_dir, "report.md"), encoding="utf-8") as f:
        lines = f.read().splitlines()
    body = [("#" + line if line.startswith("#") else line) for line in lines[1:]]
    return "\n".join(body).strip()


def _overall(report: dict[str, Any], split: str, key: str = "predicted/depth") -> dict[str, float] | None:
    entry = report.get("splits", {}).get(split, {}).get("rotation", {}).get(key, {})
    return entry.get("overall") or None


def _aim_lines(report: dict[str, Any]) -> list[str]:
    overall = _overall(report, "test")
    if not overall or "acc_pi6" not in overall:
        return ["The aim could not be checked: the FP32 report has no `test` split."]
    acc, med = overall["acc_pi6"], overall["med_err_deg"]
    met = acc >= AIM["acc_pi6"] and med <= AIM["med_err_deg"]
    return [f"Aim on held-out objects of seen categories (test split, depth solver, failures counted as pi): "
            f"Acc@pi/6 >= {AIM['acc_pi6']} and MedErr <= {AIM['med_err_deg']} deg. Measured: Acc@pi/6 "
            f"{acc:.3f}, MedErr {med:.1f} deg: **{'met' if met else 'not met'}**."]


def run_chain(run: str) -> list[str]:
    """The run directories that led to ``run``, first run first: each ``--init-from`` points at its parent's."""
    chain = [os.path.normpath(run)]
    while True:
        parent = _load_json(os.path.join(chain[0], "config.json"))["train"].get("init_from")
        if not parent:
            return chain
        parent_run = os.path.normpath(os.path.dirname(parent))
        if parent_run in chain:
            raise SystemExit(f"--run {run}: the --init-from chain loops at {parent_run}")
        chain.insert(0, parent_run)


def _curriculum_line(train: dict[str, Any]) -> str:
    budget = (f"stage shares {train.get('stage_fractions')} of a {train.get('time_budget_minutes')} min wall-clock "
              "budget" if train.get("time_budget_minutes") else
              f"stage steps {train.get('stage_steps')} / epochs {train.get('stage_epochs')}")
    if train.get("init_from"):
        return (f"- Fine-tuning: weights of `{train['init_from']}`, fresh optimiser and schedule, starting in stage "
                f"{train.get('start_stage', 1)}; {budget}.")
    return f"- Curriculum: stage 1 starmap, stage 2 + canview, stage 3 + depth; {budget}."


def _run_lines(run: str) -> tuple[list[str], float]:
    """The card's lines of one run and its wall time (s)."""
    config = _load_json(os.path.join(run, "config.json"))
    summary = _load_json(os.path.join(run, "summary.json"))
    train, loss = config["train"], config["loss"]
    wall_s = float(summary.get("wall_time_s", 0.0))
    metrics = summary.get("metrics", {})
    steps = int(summary.get("progress", {}).get("step", 0))
    crops = steps * int(train["batch_size"]) * int(train.get("world_size") or 1)
    epochs = crops / max(int(config.get("steps_per_epoch", 0)) * int(train["batch_size"]), 1)
    lines = [
        f"- Loss weights {json.dumps(loss)}; heatmap sigma {train.get('sigma') or 'default (1.75 at 64, scaled)'}"
        f" grid px; RMSprop lr {train['lr']}, batch {train['batch_size']}, lr x{train['lr_drop_factor']} after "
        f"{train['lr_drop_at']} of the last stage; augmentation {'off' if train['no_augment'] else 'on'}.",
        _curriculum_line(train),
        f"- Command: `{train['command']}` (torch {train.get('torch')}, world size {train.get('world_size')}).",
        f"- Trained {steps} steps ({crops} crops, {epochs:.1f} epochs) in {wall_s / 60:.1f} min wall time on the CPU "
        f"(`{os.path.join(run, 'summary.json')}`; loss curves in `train_log.csv`, `val_log.csv`).",
        f"- Final validation ({metrics.get('n')} val crops, depth solver): Acc@pi/6 "
        f"{float(metrics.get('acc_pi6', float('nan'))):.3f}, MedErr "
        f"{float(metrics.get('med_err_deg', float('nan'))):.1f} deg.",
    ]
    return lines, wall_s


def _training_lines(run: str) -> list[str]:
    chain = run_chain(run)
    model = _load_json(os.path.join(run, "config.json"))["model"]
    preset = _load_json(os.path.join(run, "config.json"))["train"]["preset"]
    lines = [f"- Preset `{preset}`: {json.dumps(model)}"]
    total_s = 0.0
    for i, part in enumerate(chain, start=1):
        part_lines, wall_s = _run_lines(part)
        total_s += wall_s
        if len(chain) > 1:
            lines += ["", f"Run {i} of {len(chain)}: `{part}`", ""]
        lines += part_lines
    if len(chain) > 1:
        lines += ["", f"Total training wall time over the {len(chain)} runs: {total_s / 60:.1f} min."]
    return lines


def _data_lines(data: str) -> list[str]:
    manifest = _load_json(os.path.join(data, "manifest.json"))
    cfg = manifest["config"]
    sizes = ", ".join(f"{k} {v['samples']}" for k, v in manifest["splits"].items())
    return [
        f"- Synthetic data from `python -m training.synthetic.generate --out {data} --train {cfg['train']} "
        f"--val {cfg['val']} --test {cfg['test']} --novel {cfg['novel']} --size {cfg['size']} --seed {cfg['seed']}`"
        f" ({cfg['image_format']} images).",
        f"- Splits: {sizes}. Seen categories: {', '.join(cfg['seen_categories'])}. Novel (never trained on): "
        f"{', '.join(cfg['novel_categories'])}.",
        "- Meshes are procedural (training/synthetic): no third-party mesh or image data is used.",
    ]


def build_card(args: argparse.Namespace) -> str:
    config = _load_json(os.path.join(args.run, "config.json"))
    data = config["train"]["data"]
    fp32 = _load_json(os.path.join(args.fp32_report, "report.json"))
    size_mib = os.path.getsize(args.model) / 2**20
    parts = [
        "# Model card: starmap_default",
        "",
        f"`{os.path.basename(args.model)}` ({size_mib:.2f} MiB, sha256 `{_sha256(args.model)}`) and its static "
        f"INT8 sibling. StarMap (Zhou et al., ECCV 2018): a stacked Hourglass that outputs the starmap heatmap, "
        "canonical (CanView) coordinates and depth; decoded by starmap_ros's numpy core.",
        "",
        "## Data", "", *_data_lines(data), "",
        "## Training", "", *_training_lines(args.run), "",
        "## Accuracy", "", *_aim_lines(fp32), "",
        "Reproduce the tables with the commands in each section's heading line "
        "(`python -m training.evaluate ...`).", "",
        "### FP32 (ONNX Runtime)", "", f"`python -m training.evaluate --model {args.model} --data {data} "
        f"--split test novel --out {args.fp32_report}`", "", _report_body(args.fp32_report), "",
    ]
    if args.int8_report:
        int8_model = args.model.replace(".onnx", "_int8.onnx")
        parts += ["### INT8 (static QDQ, ONNX Runtime)", "", f"`python -m training.evaluate --model {int8_model} "
                  f"--data {data} --split test novel --out {args.int8_report}`", "", _report_body(args.int8_report),
                  ""]
    parts += ["## Limitations", "", *[f"- {line}" for line in args.limitation], ""]
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m training.model_card", description=__doc__.split("\n\n")[0])
    p.add_argument("--run", required=True, help="training run directory (config.json, summary.json)")
    p.add_argument("--model", required=True, help="the shipped FP32 ONNX file")
    p.add_argument("--fp32-report", required=True, help="training.evaluate output directory of the FP32 model")
    p.add_argument("--int8-report", default=None, help="training.evaluate output directory of the INT8 model")
    p.add_argument("--limitation", action="append", default=[], help="a limitation line (repeatable)")
    p.add_argument("--out", required=True, help="Markdown file to write")
    args = p.parse_args(argv)
    card = build_card(args)
    with open(args.out, "w", encoding="utf-8") as f:
        f.write(card)
    print(args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
