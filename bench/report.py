"""BENCHMARKS.md from the suite's results dict: the machine, the targets table, and one table per area.

Every figure is written as "median [min - max]" over the repeats of this one run; ``n`` is in the JSON. The
per-area tables are in ``bench.report_sections``.
"""

from __future__ import annotations

from bench.machine import machine_lines
from bench.report_sections import (
    bag_section,
    crop_section,
    decode_section,
    fmt,
    latency_section,
    node_section,
    presets_section,
    roofline_section,
)
from starmap_ros.core.tables import markdown_table


def _measured(row: dict) -> str:
    value = row["measured"]
    if value is None:
        return "n/a"
    if row["unit"] == "%":
        return f"{value * 100:.1f}%"
    if row["unit"] == "x":
        return f"{value:.2f}x"
    return f"{value:.2f} {row['unit']}"


def _limit(row: dict) -> str:
    if row["limit"] is None:
        return ""
    limit = f"{row['limit'] * 100:.0f}%" if row["unit"] == "%" else f"{row['limit']:g}{row['unit']}"
    return f"{row['sense']} {limit}"


def targets_section(targets: list[dict]) -> list[str]:
    rows = [
        [t["target"], t["scope"], _measured(t), _limit(t), f"**{t['status']}**", t["margin"], t["note"]]
        for t in targets
    ]
    return [
        "## Targets",
        "",
        *markdown_table(["Target", "Scope", "Measured", "Limit", "Status", "Margin", "Note"], rows),
        "",
    ]


def generation_section(gen: dict) -> list[str]:
    lines = ["## Synthetic generation and training", ""]
    syn = gen.get("synthetic")
    if syn:
        lines.append(
            f"- Synthetic generation ({syn['size']}x{syn['size']}, one worker, render + PNG write): "
            f"**{syn['images_per_s']['median']:.1f} images/s** {fmt(syn['images_per_s'], 1)}"
        )
    step = gen.get("training_step")
    if step:
        lines.append(
            f"- Training step ({step['preset']}, batch {step['batch_size']}, {step['threads']} threads, "
            f"loader in-process): **{step['images_per_s']['median']:.1f} images/s** "
            f"{fmt(step['images_per_s'], 1)}; loader {fmt(step['loader_ms'], 0)} ms, step "
            f"{fmt(step['step_ms'], 0)} ms per batch; loader share **{step['loader_share'] * 100:.1f}%**"
        )
    comparison = gen.get("training_step_comparison")
    if comparison:
        current, new = comparison["current"]["images_per_s"], comparison["new"]["images_per_s"]
        lines.append(
            f"- New training step against the current one ({comparison['rounds']} interleaved rounds each): "
            f"current **{current['median']:.1f}** {fmt(current, 1)}, new **{new['median']:.1f}** {fmt(new, 1)} "
            f"images/s: **{comparison['speedup']:.2f}x** (target >= 1.3x; the new step's precision path: "
            f"{comparison['new'].get('precision', 'see JSON')})"
        )
    return lines + [""]


def model_table_section(table: dict) -> list[str]:
    """The trained candidates' accuracy/latency table (``training.model_table``, written by ``make model``),
    included as measured there: its own latency run on this kind of machine, not this suite's."""
    body = table["text"].strip().splitlines()
    body = body[1:] if body and body[0].startswith("#") else body
    return ["## Trained models: accuracy and latency", "",
            f"Included from `{table['path']}` (`make model`: `python -m training.model_table`, its own interleaved "
            "latency run; the model card has the same table). The shipped model is the row marked chosen.", "",
            *body, ""]


def render_markdown(results: dict) -> str:
    """The whole BENCHMARKS.md text."""
    lines = [
        "# Benchmarks",
        "",
        f"Written by `{results['command']}` ({results['mode']} mode) on {results['started']}; the whole run "
        f"took {results['wall_s'] / 60:.1f} min. Every figure is median [min - max] over the repeats of "
        "this one run (counts in the JSON), the compared cases measured interleaved. Regenerate with "
        "`make bench` (`python -m bench.run`; `--quick` for the seconds-long smoke run CI does).",
        "",
        "The models have random weights (speed does not depend on them) with the last starmap filter "
        "rescaled so that crops show trained-like peak counts (`bench.models`); accuracy comes from the "
        "trained model only. Latency figures are per crop; ratios compare medians.",
        "",
        "## Machine",
        "",
        *machine_lines(results["machine"]),
        "",
    ]
    lines += targets_section(results["targets"])
    if results.get("model_latency"):
        lines += latency_section(results["model_latency"])
        lines += presets_section(results["model_latency"], results.get("accuracy", {}))
    if results.get("roofline"):
        lines += roofline_section(results["roofline"])
    if results.get("node_overhead"):
        lines += node_section(results["node_overhead"], results.get("transport_floor"))
    if results.get("decode_cost"):
        lines += decode_section(results["decode_cost"])
    if results.get("crop_cost"):
        lines += crop_section(results["crop_cost"])
    if results.get("bag_tools"):
        lines += bag_section(results["bag_tools"])
    if results.get("generation"):
        lines += generation_section(results["generation"])
    if results.get("model_table"):
        lines += model_table_section(results["model_table"])
    return "\n".join(lines).rstrip() + "\n"
