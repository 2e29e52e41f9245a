"""The soak's configuration, the figures it derives from a run, its bounds, and its report files.

``SoakConfig`` holds what to run and the bounds; ``RunRecord`` what the drive loop saw (sent stamps, memory
samples); the ``*_figures`` functions turn a record and the driver's answers and /diagnostics into figures
(latency in ms, gaps in s, memory in MiB); ``check_bounds`` decides pass / fail per bound; ``write_report``
writes soak.json and soak.md. No DDS here: ``starmap_ros.tools.soak`` runs the node and calls these.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from starmap_ros.core.tables import markdown_table
from starmap_ros.ros.diagnostics import IMAGE_DROP_REASONS
from starmap_ros.tools.node_driver import NodeDriver

DEFAULT_DOMAIN_ID = 88


@dataclass(frozen=True)
class SoakConfig:
    """What to run: seconds (total, warm-up included), warmup (s), rate (Hz), image size (px), objects per
    frame, model (None = shipped or tiny), node threads, domain id, output folder, and the bounds."""

    seconds: float = 60.0
    warmup: float = 10.0
    rate: float = 30.0
    width: int = 640
    height: int = 480
    objects: int = 5
    model: str | None = None
    threads: int = 2
    domain_id: int = DEFAULT_DOMAIN_ID
    out: str = "reports/soak"
    max_rss_growth: float = 0.05
    max_p99_ms: float = 500.0
    max_diagnostics_gap_s: float = 2.5

    def __post_init__(self) -> None:
        checks = [
            (self.seconds > 0, "--seconds must be > 0"),
            (0 <= self.warmup < self.seconds, "--warmup must be >= 0 and below --seconds"),
            (0 < self.rate <= 200, "--rate must be in (0, 200] Hz"),
            (self.width >= 64 and self.height >= 64, "--width and --height must be >= 64 px"),
            (1 <= self.objects <= 50, "--objects must be 1-50"),
            (0 <= self.domain_id <= 232, "--domain-id must be 0-232"),
            (
                self.max_rss_growth >= 0 and self.max_p99_ms > 0 and self.max_diagnostics_gap_s > 0,
                "bounds must be positive",
            ),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)


@dataclass
class RunRecord:
    """What the drive loop saw: sent stamps, (time since start s, RSS KiB) samples, warm-up end time."""

    sent: list
    rss: list
    started_s: float
    warmup_end_s: float
    stopped_s: float = 0.0


def _percentile(values, q: float) -> float | None:
    return float(np.percentile(values, q)) if len(values) else None


def latency_figures(record: RunRecord, driver: NodeDriver) -> dict:
    """Answers and latency (ms) of the frames sent after warm-up; all frames' answer count."""
    warm_stamp = record.sent[0] + int((record.warmup_end_s - record.started_s) * 1e9) if record.sent else 0
    latencies, answered = [], 0
    for stamp in record.sent:
        answer = driver.answered(stamp)
        if answer is None:
            continue
        answered += 1
        if stamp >= warm_stamp:
            latencies.append((answer[0] - stamp) / 1e6)
    return {
        "sent": len(record.sent),
        "answered": answered,
        "answered_fraction": answered / len(record.sent) if record.sent else 0.0,
        "latency_ms_p50": _percentile(latencies, 50),
        "latency_ms_p99": _percentile(latencies, 99),
        "latency_ms_max": max(latencies, default=None),
        "latency_samples": len(latencies),
    }


def diagnostics_figures(record: RunRecord, driver: NodeDriver) -> dict:
    """Largest gap (s) between /diagnostics arrivals from the end of warm-up to the end of the run."""
    arrivals = [
        d.received_s
        for d in driver.diagnostics_since(record.warmup_end_s)
        if d.received_s <= record.stopped_s
    ]
    edges = [record.warmup_end_s, *arrivals, record.stopped_s]
    return {"diagnostics_messages": len(arrivals), "diagnostics_max_gap_s": float(np.max(np.diff(edges)))}


def accounting_figures(final, sent: int) -> dict:
    """The node's own account of every image it received (from its last /diagnostics totals)."""
    if final is None:
        return {"accounted": False, "note": "no /diagnostics message received"}
    drops = {reason: final.count(f"dropped_{reason}") for reason in IMAGE_DROP_REASONS}
    received = final.count("received_images_total")
    frames, pending = final.count("frames_total"), final.count("pending_images")
    return {
        "node_received_images": received,
        "node_frames_published": frames,
        "node_pending_images": pending,
        "node_image_drops": {k: v for k, v in drops.items() if v},
        "lost_in_transport": sent - received,
        "box_drops": {
            k[len("dropped_") :]: int(v) for k, v in final.values.items() if k.startswith("dropped_box_")
        },
        "accounted": received == frames + sum(drops.values()) + pending and received <= sent,
    }


def memory_figures(record: RunRecord) -> dict:
    """RSS (MiB) baseline after warm-up, at the end, its maximum, and the relative growth."""
    warm = record.warmup_end_s - record.started_s
    after = [(t, kib) for t, kib in record.rss if t >= warm and kib is not None]
    if len(after) < 2:
        return {"rss_growth": None, "note": "too few memory samples after warm-up"}
    baseline = float(np.median([kib for t, kib in after if t <= after[0][0] + 2.0]))
    tail = [kib for _, kib in after[-max(1, len(after) // 10) :]]
    end = float(np.median(tail))
    return {
        "rss_mib_baseline": baseline / 1024,
        "rss_mib_end": end / 1024,
        "rss_mib_max": max(kib for _, kib in after) / 1024,
        "rss_growth": (end - baseline) / baseline,
        "rss_samples": len(after),
    }


def check_bounds(config: SoakConfig, figures: dict) -> dict[str, bool]:
    p99, growth = figures.get("latency_ms_p99"), figures.get("rss_growth")
    return {
        "diagnostics_on_time": figures["diagnostics_max_gap_s"] <= config.max_diagnostics_gap_s,
        "latency_p99": p99 is not None and p99 <= config.max_p99_ms,
        "every_frame_accounted": bool(figures.get("accounted")),
        "memory_growth": growth is not None and growth <= config.max_rss_growth,
        "clean_shutdown": figures.get("node_exit_status") == 0,
    }


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return json.dumps(value) if isinstance(value, dict) else str(value)


def write_report(out: Path, config: SoakConfig, figures: dict, bounds: dict[str, bool]) -> tuple[Path, Path]:
    """soak.json (config, figures, bounds) and soak.md (the same as tables)."""
    out.mkdir(parents=True, exist_ok=True)
    report = {"config": asdict(config), "figures": figures, "bounds": bounds, "passed": all(bounds.values())}
    json_path = out / "soak.json"
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    limits = {
        "diagnostics_on_time": f"max gap <= {config.max_diagnostics_gap_s:g} s",
        "latency_p99": f"p99 <= {config.max_p99_ms:g} ms",
        "memory_growth": f"<= {config.max_rss_growth:.0%}",
        "every_frame_accounted": "received = published + drops + pending",
        "clean_shutdown": "exit status 0 on SIGINT",
    }
    lines = [
        f"# Soak: {config.seconds:g} s, {config.width}x{config.height} rgb8 at {config.rate:g} Hz, "
        f"{config.objects} detections per frame",
        "",
        f"Model: {figures['model']}",
        "",
        f"Result: **{'PASS' if report['passed'] else 'FAIL'}**",
        "",
        *markdown_table(["bound", "limit", "result"],
                        [[name, limits[name], "pass" if ok else "FAIL"] for name, ok in bounds.items()]),
        "",
        *markdown_table(["figure", "value"], [[key, _fmt(value)] for key, value in figures.items() if key != "model"]),
        "",
        "Latency is answer arrival (~/poses) minus the image stamp, same host clock, frames sent after "
        f"the {config.warmup:g} s warm-up. lost_in_transport = frames sent that the node never received "
        "(best-effort input QoS); the node cannot count those itself.",
    ]
    md_path = out / "soak.md"
    md_path.write_text("\n".join(lines) + "\n")
    return json_path, md_path
