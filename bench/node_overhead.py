"""Node overhead through the real rclpy node over DDS on loopback: everything but the model, per frame.

The node runs as its own process (``python -m starmap_ros.ros.node``, box-table detections, the package's Fast
DDS profile: shared memory with a 16 MiB segment). This process publishes a 640x480 rgb8 image and its box
table (1 or 8 boxes) with a fresh stamp, waits for the node's ``~/poses`` of that stamp, and only then sends
the next frame, so frames never queue. Per frame:

- latency = arrival of ``~/poses`` here - the image stamp (image and detections in, crops, model, decode,
  messages out, both transports);
- model = the node's own ``StarMapSession`` time for that frame: the node publishes /diagnostics every
  0.1 s and the next frame is only sent once the period holding this one has been reported, so that
  period's ``inference_ms_mean`` is this frame's alone;
- overhead = latency - model, and its share of the model time (medians over the frames).

Random weights make random starmaps with far more peaks than a trained model finds, so the bench sets the
node's ``peak_threshold`` such that the model finds about ``TARGET_PEAKS`` peaks per crop on this scene.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import yaml

from bench.models import BENCH_CATEGORY, image_like
from bench.timing import summarize
from starmap_ros.core.crop import crop_transform_for_box, warp_crop
from starmap_ros.core.decode import find_peaks
from starmap_ros.ros.dds_env import dds_environment
from starmap_ros.runtime.session import StarMapSession
from starmap_ros.tools.node_driver import NodeDriver, box_table
from starmap_ros.tools.node_process import LoggedProcess, NodeProcess, ros_process, stop_quietly

REPO = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT = 640, 480
TARGET_PEAKS = 12
DIAGNOSTICS_PERIOD_S = 0.1  # the node's smallest: each frame gets a /diagnostics period of its own


def scene(objects: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A 640x480 RGB image of smooth noise and ``objects`` boxes on a grid, (N, 4) x_min, y_min, x_max, y_max
    in image pixels."""
    image = image_like(HEIGHT, WIDTH, seed)
    boxes = [
        [20 + 150 * (i % 4), 30 + 220 * (i // 4), 150 + 150 * (i % 4), 190 + 220 * (i // 4)]
        for i in range(objects)
    ]
    return np.ascontiguousarray(image), np.array(boxes, dtype=np.float64)


def calibrated_threshold(
    model_path, image: np.ndarray, boxes: np.ndarray, threads: int, peaks: int = TARGET_PEAKS
) -> tuple[float, float]:
    """(peak_threshold in [0, 1] giving about ``peaks`` peaks per crop of ``boxes``, the resulting mean)."""
    session = StarMapSession(model_path, threads=threads)
    size = session.input_size
    crops = np.stack([warp_crop(image, crop_transform_for_box(b, size, 1.5, image.shape)) for b in boxes])
    outputs = session.run(session.spec.normalize(crops))
    kth = []
    for out in outputs:
        scores = find_peaks(out[0], -1e30)[2]
        kth.append(scores[min(peaks, len(scores)) - 1] - 1e-6)
    threshold = float(np.clip(np.median(kth), 0.0, 1.0))  # the node parameter's range
    found = [len(find_peaks(out[0], threshold)[2]) for out in outputs]
    return threshold, float(np.mean(found))


def _params_file(folder: Path, model_path, threads: int, threshold: float, precision: str | None) -> Path:
    config = yaml.safe_load((REPO / "config" / "starmap.yaml").read_text(encoding="utf-8"))
    params = next(iter(config.values()))["ros__parameters"]
    params.update(
        model_path=str(model_path),
        detections_type="box_table",
        threads=int(threads),
        class_names=BENCH_CATEGORY,
        peak_threshold=float(threshold),
        diagnostics_period=DIAGNOSTICS_PERIOD_S,
    )
    if precision is not None:
        params["precision"] = precision
    path = folder / "node_params.yaml"
    path.write_text(yaml.safe_dump(config), encoding="utf-8")
    return path


def _frames_total(driver: NodeDriver) -> int:
    latest = driver.latest_diagnostics()
    return latest.count("frames_total") if latest is not None else 0


def _send(driver: NodeDriver, image_msg, boxes: np.ndarray) -> int:
    """Publish the image and its box table with the current time as stamp; returns the stamp (ns)."""
    now = time.time_ns()
    return driver.publish(image_msg, driver.detections_message(box_table(boxes), now), stamp_ns=now)


def _answer_ns(driver: NodeDriver, stamp: int, timeout_s: float) -> int | None:
    """Arrival time (ns) of the ~/poses answering ``stamp``, or None after ``timeout_s``."""
    try:
        return driver.wait_until(lambda: driver.answered(stamp), timeout_s, "an answer")[0]
    except TimeoutError:
        return None


def _timed_frame(driver: NodeDriver, image_msg, boxes: np.ndarray, timeout_s: float) -> tuple[float, float]:
    """(latency ms, the node's model ms) of one frame: send it, wait for its ~/poses, then for the
    /diagnostics message whose period holds it (no other frame is in flight, so that period holds only it)."""
    before = _frames_total(driver)
    stamp = _send(driver, image_msg, boxes)
    arrival = _answer_ns(driver, stamp, timeout_s)
    if arrival is None:
        raise RuntimeError(f"node overhead: no ~/poses within {timeout_s} s for a frame of {len(boxes)} "
                           f"objects (see the node log)")
    try:
        driver.wait_until(lambda: _frames_total(driver) > before, timeout_s, "the frame's /diagnostics")
    except TimeoutError:
        pass  # reported below
    latest = driver.latest_diagnostics()
    values = latest.values if latest is not None else {}
    if int(values.get("frames_total", 0)) != before + 1:
        raise RuntimeError(f"node overhead: /diagnostics did not report exactly this frame (frames_total "
                           f"{values.get('frames_total')} after {before}); does another client feed the "
                           f"node?")
    return (arrival - stamp) / 1e6, float(values["inference_ms_mean"])


def _block(driver: NodeDriver, image_msg, boxes: np.ndarray, frames: int, timeout_s: float) -> dict:
    """Overhead figures of ``frames`` timed frames with these boxes (after two untimed warm-up frames)."""
    pairs = [_timed_frame(driver, image_msg, boxes, timeout_s) for _ in range(frames + 2)][2:]
    latency, model = np.array(pairs).T
    overhead = latency - model
    return {"objects": len(boxes), "frames": frames, "latency_ms": summarize(latency),
            "model_ms": float(np.median(model)), "model_ms_stats": summarize(model),
            "overhead_ms": summarize(overhead), "overhead_share": float(np.median(overhead / model))}


def _wait_until_ready(driver: NodeDriver, process: LoggedProcess, image_msg, boxes, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not process.running():
            raise RuntimeError(
                f"node overhead: the node exited with status {process.process.returncode}; log: "
                f"{process.log_text()[-2000:]}"
            )
        if _answer_ns(driver, _send(driver, image_msg, boxes), 0.5) is not None:
            return
    raise RuntimeError(f"node overhead: no output from the node within {timeout_s} s (log {process.log_path})")


def _set_dds_environment(domain_id: int) -> None:
    """This process's DDS settings (loopback, the domain, the package's Fast DDS profile); rclpy reads them
    when a context and its participant are created."""
    env = dds_environment(domain_id)
    keys = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
            "FASTDDS_DEFAULT_PROFILES_FILE")
    os.environ.update({k: env[k] for k in keys})


@contextmanager
def _serving(process: LoggedProcess, domain_id: int, image: np.ndarray, box: np.ndarray, ready_timeout_s: float):
    """Start ``process`` (the node or the echo node) and a driver and wait for a first answer; yields
    (driver, image message)."""
    _set_dds_environment(domain_id)
    process.start()
    driver = None
    try:
        driver = NodeDriver(domain_id)
        image_msg = driver.image_message(image, 0)
        _wait_until_ready(driver, process, image_msg, box, ready_timeout_s)
        time.sleep(3 * DIAGNOSTICS_PERIOD_S)  # a /diagnostics message closes the start-up frames' period
        yield driver, image_msg
    finally:
        if driver is not None:
            driver.close()
        stop_quietly(process)


def measure_node_overhead(model_path, folder: Path, threads: int, frames: dict[int, int], domain_id: int,
                          precision: str | None = None, ready_timeout_s: float = 90.0) -> dict:
    """Node overhead for each object count in ``frames`` (object count -> timed frames); see the module
    docstring. ``precision`` sets the node parameter of that name (None: the node's default)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    image, all_boxes = scene(max(frames))
    threshold, peaks = calibrated_threshold(model_path, image, all_boxes, threads)
    params = _params_file(folder, model_path, threads, threshold, precision)
    node = NodeProcess(params, domain_id, folder / f"node_{Path(model_path).stem}.log", cwd=REPO)
    with _serving(node, domain_id, image, all_boxes[:1], ready_timeout_s) as (driver, image_msg):
        blocks = {int(n): _block(driver, image_msg, all_boxes[:n], count, 60.0)
                  for n, count in frames.items()}
    return {"model": str(model_path), "threads": int(threads), "precision": precision or "fp32",
            "peak_threshold": threshold, "peaks_per_crop": peaks, "blocks": blocks}


def measure_transport_floor(folder: Path, frames: int, domain_id: int, ready_timeout_s: float = 60.0) -> dict:
    """Latency of ``bench.echo_node`` (answers each image at once): rclpy + DDS alone, per frame (ms)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    image, boxes = scene(1)
    echo = ros_process("bench.echo_node", domain_id, folder / "echo_node.log", cwd=REPO)
    with _serving(echo, domain_id, image, boxes, ready_timeout_s) as (driver, image_msg):
        latencies = []
        for _ in range(frames + 2):
            stamp = _send(driver, image_msg, boxes)
            arrival = _answer_ns(driver, stamp, 10.0)
            if arrival is None:
                raise RuntimeError("transport floor: the echo node did not answer within 10 s")
            latencies.append((arrival - stamp) / 1e6)
    return {"frames": frames, "latency_ms": summarize(latencies[2:])}

