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
import signal
import subprocess
import sys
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
from starmap_ros.ros.pointcloud import BOX_TABLE_DTYPE
from starmap_ros.runtime.session import StarMapSession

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


class _Client:
    """This process's side: image and box-table publishers, ``~/poses`` and /diagnostics subscribers."""

    def __init__(self, domain_id: int):
        import rclpy
        import rclpy.executors
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from sensor_msgs.msg import Image, PointCloud2

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("bench_node_overhead", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.image_pub = self.node.create_publisher(Image, "/image", 10)
        self.box_pub = self.node.create_publisher(PointCloud2, "/detections", 10)
        self.arrivals: dict[int, int] = {}
        self.diagnostics: list[tuple[float, dict]] = []
        self.node.create_subscription(PoseArray, "/starmap_node/poses", self._on_poses, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10)

    def _on_poses(self, msg) -> None:
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        self.arrivals[stamp] = time.time_ns()

    def _on_diagnostics(self, msg) -> None:
        if msg.status and msg.status[0].name.startswith("starmap_node"):
            self.diagnostics.append((time.monotonic(), {kv.key: kv.value for kv in msg.status[0].values}))

    def send(self, image_msg, boxes: np.ndarray) -> int:
        """Publish the image and its box table with the current time as stamp; returns the stamp (ns)."""
        from starmap_ros.ros.pointcloud import structured_to_pointcloud2

        now = time.time_ns()
        image_msg.header.stamp.sec, image_msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
        table = np.zeros(len(boxes), dtype=BOX_TABLE_DTYPE)
        for i, box in enumerate(boxes):
            table[i] = (*box, 0.9, 0)
        self.box_pub.publish(structured_to_pointcloud2(table, image_msg.header))
        self.image_pub.publish(image_msg)
        return now

    def wait_for(self, stamp: int, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while stamp not in self.arrivals and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
        return stamp in self.arrivals

    def idle(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _frames_total(client: _Client) -> int:
    return int(client.diagnostics[-1][1]["frames_total"]) if client.diagnostics else 0


def _timed_frame(client: _Client, image_msg, boxes: np.ndarray, timeout_s: float) -> tuple[float, float]:
    """(latency ms, the node's model ms) of one frame: send it, wait for its ~/poses, then for the
    /diagnostics message whose period holds it (no other frame is in flight, so that period holds only it)."""
    before = _frames_total(client)
    stamp = client.send(image_msg, boxes)
    if not client.wait_for(stamp, timeout_s):
        raise RuntimeError(f"node overhead: no ~/poses within {timeout_s} s for a frame of {len(boxes)} "
                           f"objects (see the node log)")
    deadline = time.monotonic() + timeout_s
    while _frames_total(client) <= before and time.monotonic() < deadline:
        client.executor.spin_once(timeout_sec=0.01)
    values = client.diagnostics[-1][1] if client.diagnostics else {}
    if int(values.get("frames_total", 0)) != before + 1:
        raise RuntimeError(f"node overhead: /diagnostics did not report exactly this frame (frames_total "
                           f"{values.get('frames_total')} after {before}); does another client feed the "
                           f"node?")
    return (client.arrivals[stamp] - stamp) / 1e6, float(values["inference_ms_mean"])


def _block(client: _Client, image_msg, boxes: np.ndarray, frames: int, timeout_s: float) -> dict:
    """Overhead figures of ``frames`` timed frames with these boxes (after two untimed warm-up frames)."""
    pairs = [_timed_frame(client, image_msg, boxes, timeout_s) for _ in range(frames + 2)][2:]
    latency, model = np.array(pairs).T
    overhead = latency - model
    return {"objects": len(boxes), "frames": frames, "latency_ms": summarize(latency),
            "model_ms": float(np.median(model)), "model_ms_stats": summarize(model),
            "overhead_ms": summarize(overhead), "overhead_share": float(np.median(overhead / model))}


def _wait_until_ready(client: _Client, node: subprocess.Popen, image_msg, boxes, timeout_s: float,
                      log: Path) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if node.poll() is not None:
            raise RuntimeError(
                f"node overhead: the node exited with status {node.returncode}; log: "
                f"{log.read_text(encoding='utf-8')[-2000:]}"
            )
        if client.wait_for(client.send(image_msg, boxes), 0.5):
            return
    raise RuntimeError(f"node overhead: no output from the node within {timeout_s} s (log {log})")


def _set_dds_environment(domain_id: int) -> dict:
    """This process's DDS settings (loopback, the domain, the package's Fast DDS profile), also returned for
    the child process; rclpy reads them when a context and its participant are created."""
    env = dds_environment(domain_id)
    keys = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
            "FASTDDS_DEFAULT_PROFILES_FILE")
    os.environ.update({k: env[k] for k in keys})
    return env


@contextmanager
def _serving(module_args: list[str], domain_id: int, log: Path, image: np.ndarray, box: np.ndarray,
             ready_timeout_s: float):
    """Start ``python -m <module_args>`` and a client and wait for a first answer; yields (client, image
    message)."""
    from starmap_ros.ros.image_codec import array_to_image

    env = _set_dds_environment(domain_id)
    with open(log, "w", encoding="utf-8") as handle:
        process = subprocess.Popen([sys.executable, "-m", *module_args], cwd=REPO, env=env, stdout=handle,
                                   stderr=subprocess.STDOUT)
    client = None
    try:
        client = _Client(domain_id)
        image_msg = array_to_image(image, "rgb8")
        image_msg.header.frame_id = "camera_optical_frame"
        _wait_until_ready(client, process, image_msg, box, ready_timeout_s, log)
        client.idle(3 * DIAGNOSTICS_PERIOD_S)  # a /diagnostics message closes the start-up frames' period
        yield client, image_msg
    finally:
        if client is not None:
            client.close()
        _stop(process)


def measure_node_overhead(model_path, folder: Path, threads: int, frames: dict[int, int], domain_id: int,
                          precision: str | None = None, ready_timeout_s: float = 90.0) -> dict:
    """Node overhead for each object count in ``frames`` (object count -> timed frames); see the module
    docstring. ``precision`` sets the node parameter of that name (None: the node's default)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    image, all_boxes = scene(max(frames))
    threshold, peaks = calibrated_threshold(model_path, image, all_boxes, threads)
    params = _params_file(folder, model_path, threads, threshold, precision)
    args = ["starmap_ros.ros.node", "--ros-args", "--params-file", str(params)]
    log = folder / f"node_{Path(model_path).stem}.log"
    with _serving(args, domain_id, log, image, all_boxes[:1], ready_timeout_s) as (client, image_msg):
        blocks = {int(n): _block(client, image_msg, all_boxes[:n], count, 60.0)
                  for n, count in frames.items()}
    return {"model": str(model_path), "threads": int(threads), "precision": precision or "fp32",
            "peak_threshold": threshold, "peaks_per_crop": peaks, "blocks": blocks}


def measure_transport_floor(folder: Path, frames: int, domain_id: int, ready_timeout_s: float = 60.0) -> dict:
    """Latency of ``bench.echo_node`` (answers each image at once): rclpy + DDS alone, per frame (ms)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    image, boxes = scene(1)
    with _serving(["bench.echo_node"], domain_id, folder / "echo_node.log", image, boxes,
                  ready_timeout_s) as (client, image_msg):
        latencies = []
        for _ in range(frames + 2):
            stamp = client.send(image_msg, boxes)
            if not client.wait_for(stamp, 10.0):
                raise RuntimeError("transport floor: the echo node did not answer within 10 s")
            latencies.append((client.arrivals[stamp] - stamp) / 1e6)
    return {"frames": frames, "latency_ms": summarize(latencies[2:])}


def _stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
