"""Soak test: the real node over DDS on loopback under camera-rate load, with bounds and a report.

``python -m starmap_ros.tools.soak [--seconds 60]`` (``make soak``) starts ``starmap_node`` in a child process
(box-table detections, the package's Fast DDS profile, loopback-only discovery on ``--domain-id``) and drives
it from this process: 640x480 rgb8 images at 30 Hz, each with a box table of 5 detections and the same stamp.
It listens to ~/poses (one answer per processed frame) and /diagnostics, and samples the node's resident
memory (VmRSS in /proc/<pid>/status) twice a second.

The first ``--warmup`` seconds are warm-up (memory baseline, caches). The run passes when, after warm-up:
- diagnostics keep arriving: the largest gap between /diagnostics messages is <= ``--max-diagnostics-gap-s``;
- latency (answer arrival - image stamp, the same host clock) has p99 <= ``--max-p99-ms`` (p50 reported);
- every frame is accounted for: the node's received images = frames published + drops by reason + pending
  (its final /diagnostics totals); frames sent but never received were lost in transport (reported: the node
  cannot see them);
- resident memory at the end (median of the last tenth of the samples) exceeds the post-warm-up baseline
  (median of the first two seconds after warm-up) by at most ``--max-rss-growth`` (5 %);
- the node stops on SIGINT with exit status 0.
It writes ``soak.json``, ``soak.md`` and the node's log to ``--out`` (reports/soak) and exits 1 when a bound
fails (2 when the node cannot be started). Model: ``--model``, else the shipped
starmap_ros/models/starmap_default.onnx when present, else a tiny generated model (the report says which).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from starmap_ros.ros.dds_env import dds_environment
from starmap_ros.runtime.package_files import DEFAULT_MODEL, find_package_file
from starmap_ros.tools.node_driver import NodeDriver, blob_image, box_table
from starmap_ros.tools.node_process import NodeProcess, stop_quietly, write_params_file
from starmap_ros.tools.soak_report import (
    RunRecord,
    SoakConfig,
    accounting_figures,
    check_bounds,
    diagnostics_figures,
    latency_figures,
    memory_figures,
    write_report,
)
from starmap_ros.tools.tiny_model import write_tiny_model


def choose_model(config: SoakConfig, folder: Path) -> tuple[Path, str]:
    """(model file, description for the report)."""
    if config.model:
        path = Path(config.model)
        if not path.is_file():
            raise FileNotFoundError(f"--model {path} does not exist")
        return path, f"given: {path}"
    shipped = find_package_file(DEFAULT_MODEL)
    if shipped is not None:
        return shipped, f"shipped: {shipped}"
    path = write_tiny_model(folder / "soak_tiny.onnx")
    return path, f"tiny generated (no shipped {DEFAULT_MODEL}): {path}"


def frame_boxes(config: SoakConfig) -> np.ndarray:
    """``objects`` square boxes (N, 4), a fifth of the image height each, spread across the image's middle."""
    side = config.height / 5.0
    x0 = np.linspace(0.05 * config.width, 0.95 * config.width - side, config.objects)
    y0 = np.full(config.objects, (config.height - side) / 2.0)
    return np.stack([x0, y0, x0 + side, y0 + side], axis=1)


def drive(config: SoakConfig, driver: NodeDriver, process: NodeProcess, progress=None) -> RunRecord:
    """Publish frames at ``rate`` for ``seconds`` and sample the node's memory twice a second."""
    image_msg = driver.image_message(blob_image(config.height, config.width, frame_boxes(config)), 0)
    boxes_msg = driver.detections_message(box_table(frame_boxes(config)), 0)
    start = time.monotonic()
    record = RunRecord([], [], start, start + config.warmup)
    period, next_tick, next_sample = 1.0 / config.rate, start, start
    while (now := time.monotonic()) < start + config.seconds:
        if now >= next_sample:
            record.rss.append((now - start, process.rss_kib()))
            next_sample += 0.5
        if now >= next_tick:
            record.sent.append(driver.publish(image_msg, boxes_msg, stamp_ns=time.time_ns()))
            next_tick += period
            if progress is not None:
                progress.update(1)
        time.sleep(max(0.0, min(next_tick, next_sample) - time.monotonic()))
    record.stopped_s = time.monotonic()
    return record


def _progress(config: SoakConfig):
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    # disable=None: no bar when the output is not a terminal (CI logs, make soak | tee)
    return tqdm(total=int(config.seconds * config.rate), unit="frame", desc="soak", leave=False, disable=None)


def run_soak(config: SoakConfig, log=print) -> tuple[dict, dict[str, bool]]:
    """Run the soak (see the module docstring); returns (figures, bounds). Sets this process's DDS
    environment (domain, loopback, Fast DDS profile) before its first participant: run it in its own
    process."""
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.update(dds_environment(config.domain_id))  # this process's participant uses the profile too
    model, described = choose_model(config, out)
    params = write_params_file(
        out / "soak_params.yaml",
        {
            "model_path": str(model),
            "detections_type": "box_table",
            "threads": config.threads,
            "class_names": "box",
            "diagnostics_period": 1.0,
        },
    )
    process = NodeProcess(params, config.domain_id, out / "node.log").start()
    driver = None
    try:
        process.wait_ready(120.0)
        driver = NodeDriver(config.domain_id)
        driver.wait_for_node(30.0)
        log(f"node {process.pid} ready ({described}); driving {config.seconds:g} s at {config.rate:g} Hz")
        progress = _progress(config)
        record = drive(config, driver, process, progress)
        if progress is not None:
            progress.close()
        time.sleep(2.5)  # the last answers and two more diagnostics periods
        final = driver.latest_diagnostics()
        figures = {
            "model": described,
            **latency_figures(record, driver),
            **diagnostics_figures(record, driver),
            **accounting_figures(final, len(record.sent)),
            **memory_figures(record),
        }
    finally:
        if driver is not None:
            driver.close()
        status = stop_quietly(process)
    figures["node_exit_status"] = status
    return figures, check_bounds(config, figures)


def parse_args(argv=None) -> SoakConfig:
    d = SoakConfig()
    parser = argparse.ArgumentParser(
        prog="python -m starmap_ros.tools.soak", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--seconds", type=float, default=d.seconds, help="run time in s, warm-up included")
    parser.add_argument(
        "--warmup",
        type=float,
        default=None,
        help="warm-up in s excluded from latency and the memory baseline (default: 10, at most a "
        "quarter of --seconds)",
    )
    parser.add_argument("--rate", type=float, default=d.rate, help="frames per second")
    parser.add_argument("--width", type=int, default=d.width, help="image width in px")
    parser.add_argument("--height", type=int, default=d.height, help="image height in px")
    parser.add_argument("--objects", type=int, default=d.objects, help="detections per frame")
    parser.add_argument(
        "--model", default=None, help="StarMap .onnx (default: shipped model, else a tiny one)"
    )
    parser.add_argument("--threads", type=int, default=d.threads, help="the node's ONNX Runtime threads")
    parser.add_argument("--domain-id", type=int, default=d.domain_id, help="ROS_DOMAIN_ID (loopback only)")
    parser.add_argument("--out", default=d.out, help="report folder (soak.json, soak.md, node.log)")
    parser.add_argument(
        "--max-rss-growth",
        type=float,
        default=d.max_rss_growth,
        help="largest allowed resident-memory growth after warm-up, a fraction (0.05 = 5%%)",
    )
    parser.add_argument(
        "--max-p99-ms", type=float, default=d.max_p99_ms, help="largest allowed p99 latency, ms"
    )
    parser.add_argument(
        "--max-diagnostics-gap-s",
        type=float,
        default=d.max_diagnostics_gap_s,
        help="largest allowed gap between /diagnostics messages, s",
    )
    args = parser.parse_args(argv)
    warmup = min(10.0, args.seconds / 4.0) if args.warmup is None else args.warmup
    values = {k: v for k, v in vars(args).items() if k != "warmup"}
    try:
        return SoakConfig(warmup=warmup, **values)
    except ValueError as error:
        parser.error(str(error))


def main(argv=None) -> int:
    config = parse_args(argv)
    try:
        figures, bounds = run_soak(config)
    except (RuntimeError, FileNotFoundError, TimeoutError) as error:
        print(f"soak: cannot run: {error}", file=sys.stderr)
        return 2
    json_path, md_path = write_report(Path(config.out), config, figures, bounds)
    print(md_path.read_text())
    print(f"wrote {json_path} and {md_path}")
    return 0 if all(bounds.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
