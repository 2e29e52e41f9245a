"""Driving a ``starmap_node`` process over DDS on loopback: start and stop it, feed it frames, collect
answers.

Used by the soak harness (``starmap_ros.tools.soak``) and the reliability tests. ``NodeProcess`` runs
``python -m starmap_ros.ros.node`` with a params file in a loopback-only environment (``ROS_DOMAIN_ID``,
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and the package's Fast DDS profile, ``ros.dds_env.dds_environment``).
``NodeDriver`` is this process's side: an rclpy context on the same domain whose executor spins in a
background thread, publishers on ``/image`` and ``/detections`` (box-table PointCloud2), and subscriptions
to the node's ``~/poses`` (one answer per processed frame) and ``/diagnostics``.

Times: stamps are integer nanoseconds of the system clock (the node's ROS clock without sim time), answers
are timed with ``time.time_ns()`` on arrival, diagnostics with ``time.monotonic()`` seconds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from starmap_ros.ros.dds_env import dds_environment
from starmap_ros.ros.image_codec import array_to_image
from starmap_ros.ros.pointcloud import BOX_TABLE_DTYPE, structured_to_pointcloud2

NODE_NAME = "starmap_node"
READY_TEXT = "starmap_node ready"


def write_params_file(path, values: dict) -> Path:
    """Write a starmap_node params YAML holding ``values`` (write floats as Python floats) and return it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({f"/**/{NODE_NAME}": {"ros__parameters": dict(values)}}))
    return path


def resident_kib(pid: int) -> int | None:
    """Resident memory (VmRSS, KiB) of process ``pid`` from /proc, or None when it is gone."""
    try:
        text = Path(f"/proc/{int(pid)}/status").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return None


class NodeProcess:
    """A starmap_node subprocess. params_file: its --params-file; log_path: stdout + stderr go there;
    ros_args: more ``--ros-args`` items (e.g. ["-p", "threads:=1"]); profile: use the Fast DDS profile."""

    def __init__(self, params_file, domain_id: int, log_path, ros_args=(), profile: bool = True):
        self.params_file = Path(params_file)
        self.log_path = Path(log_path)
        self.env = dds_environment(domain_id, profile=profile)
        self.command = [
            sys.executable,
            "-m",
            "starmap_ros.ros.node",
            "--ros-args",
            "--params-file",
            str(self.params_file),
            *ros_args,
        ]
        self.process: subprocess.Popen | None = None

    def start(self) -> NodeProcess:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log_path, "w") as handle:
            self.process = subprocess.Popen(
                self.command, env=self.env, stdout=handle, stderr=subprocess.STDOUT
            )
        return self

    @property
    def pid(self) -> int:
        return self.process.pid

    def log_text(self) -> str:
        return self.log_path.read_text() if self.log_path.exists() else ""

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Wait for the node's ready line; raises RuntimeError with the log when it exits or times out."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if READY_TEXT in self.log_text():
                return
            if self.process.poll() is not None:
                raise RuntimeError(
                    f"starmap_node exited with status {self.process.returncode}:\n{self.log_text()}"
                )
            time.sleep(0.1)
        raise RuntimeError(f"starmap_node not ready after {timeout} s:\n{self.log_text()}")

    def rss_kib(self) -> int | None:
        return resident_kib(self.pid)

    def stop(self, sig=signal.SIGINT, timeout: float = 20.0) -> int | None:
        """Send ``sig`` and wait; returns the exit status, or None when it had to be killed."""
        if self.process is None:
            return None
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
                return None
        return self.process.returncode


def blob_image(height: int, width: int, boxes, blobs: int = 5, seed: int = 0) -> np.ndarray:
    """An (H, W, 3) uint8 RGB image, dark noise with ``blobs`` bright red squares inside each box, so the
    pooled test model finds keypoint peaks there. boxes: (N, 4) x_min, y_min, x_max, y_max image px."""
    rng = np.random.default_rng(seed)
    image = (rng.random((height, width, 3)) * 30).astype(np.uint8)
    for x0, y0, x1, y1 in np.asarray(boxes, dtype=np.float64).reshape(-1, 4):
        side = max(2, int(min(x1 - x0, y1 - y0) / 8))
        for _ in range(blobs):
            u = int(rng.uniform(x0 + side, max(x0 + side + 1, x1 - 2 * side)))
            v = int(rng.uniform(y0 + side, max(y0 + side + 1, y1 - 2 * side)))
            image[max(v, 0) : max(v + side, 0), max(u, 0) : max(u + side, 0)] = (255, 120, 60)
    return image


def box_table(boxes, scores=None, class_ids=None) -> np.ndarray:
    """A BOX_TABLE_DTYPE array from (N, 4) boxes (scores default 0.9, class ids 0)."""
    xyxy = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    table = np.zeros(len(xyxy), dtype=BOX_TABLE_DTYPE)
    for i, name in enumerate(("x_min", "y_min", "x_max", "y_max")):
        table[name] = xyxy[:, i]
    table["score"] = 0.9 if scores is None else scores
    table["class_id"] = 0 if class_ids is None else class_ids
    return table


def set_stamp(header, stamp_ns: int) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)


def stamp_of(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@dataclass(frozen=True)
class Diagnostics:
    """One /diagnostics status of the node: arrival (monotonic s), level (0 OK, 1 WARN, 2 ERROR), message,
    and its key/value pairs."""

    received_s: float
    level: int
    message: str
    values: dict

    def count(self, key: str) -> int:
        """An integer value (0 when absent), e.g. ``count("dropped_bad_image")``."""
        return int(float(self.values.get(key, "0")))


class NodeDriver:
    """This process's side of the node's topics (see the module docstring). Use as a context manager."""

    def __init__(self, domain_id: int, node_name: str = NODE_NAME, frame_id: str = "camera_optical_frame"):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rcl_interfaces.srv import SetParameters
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import Image, PointCloud2

        self.frame_id = frame_id
        self.node_name = node_name
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read by rcl at init: stay on this host
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(domain_id))
        self.node = rclpy.create_node("starmap_test_driver", context=self.context)
        self._lock = threading.Lock()
        self.answers: dict[int, tuple[int, int]] = {}  # stamp ns -> (arrival time ns, poses in the frame)
        self.diagnostics: list[Diagnostics] = []
        self.image_pub = self.node.create_publisher(Image, "/image", QoSProfile(depth=5))
        self.detections_pub = self.node.create_publisher(PointCloud2, "/detections", QoSProfile(depth=5))
        self.node.create_subscription(PoseArray, f"/{node_name}/poses", self._on_poses, QoSProfile(depth=200))
        self.node.create_subscription(
            DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=50)
        )
        self._set_client = self.node.create_client(SetParameters, f"/{node_name}/set_parameters")
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name="node_driver_spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def _on_poses(self, msg) -> None:
        arrival = time.time_ns()
        with self._lock:
            self.answers[stamp_of(msg)] = (arrival, len(msg.poses))

    def _on_diagnostics(self, msg) -> None:
        arrival = time.monotonic()
        for status in msg.status:
            if self.node_name in status.name:
                record = Diagnostics(
                    arrival,
                    int.from_bytes(bytes(status.level), "little"),
                    status.message,
                    {kv.key: kv.value for kv in status.values},
                )
                with self._lock:
                    self.diagnostics.append(record)

    # --- publishing --------------------------------------------------------------------------------------
    def image_message(self, image: np.ndarray, stamp_ns: int, encoding: str = "rgb8"):
        msg = array_to_image(image, encoding)
        msg.header.frame_id = self.frame_id
        set_stamp(msg.header, stamp_ns)
        return msg

    def detections_message(self, table: np.ndarray, stamp_ns: int):
        from std_msgs.msg import Header

        header = Header(frame_id=self.frame_id)
        set_stamp(header, stamp_ns)
        return structured_to_pointcloud2(table, header)

    def publish(self, image_msg=None, detections_msg=None) -> None:
        """Publish prepared messages (detections first, as a detector that answers quickly would)."""
        if detections_msg is not None:
            self.detections_pub.publish(detections_msg)
        if image_msg is not None:
            self.image_pub.publish(image_msg)

    def send(self, image: np.ndarray, table: np.ndarray | None, stamp_ns: int | None = None) -> int:
        """Publish an RGB image and (unless None) its box table with one stamp (default: now); returns it."""
        stamp = time.time_ns() if stamp_ns is None else int(stamp_ns)
        detections = None if table is None else self.detections_message(table, stamp)
        self.publish(self.image_message(image, stamp), detections)
        return stamp

    # --- waiting and reading -----------------------------------------------------------------------------
    def wait_until(self, condition, timeout: float, what: str):
        """Poll ``condition()`` until it is truthy (returned) or raise TimeoutError naming ``what``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            result = condition()
            if result:
                return result
            time.sleep(0.02)
        raise TimeoutError(f"timed out after {timeout} s waiting for {what}")

    def wait_for_node(self, timeout: float = 30.0) -> None:
        """Wait until the node subscribes to /image and /detections and answers on ~/poses."""
        self.wait_until(
            lambda: (
                self.image_pub.get_subscription_count() > 0
                and self.detections_pub.get_subscription_count() > 0
            ),
            timeout,
            "the node's subscriptions to /image and /detections",
        )

    def answered(self, stamp_ns: int) -> tuple[int, int] | None:
        with self._lock:
            return self.answers.get(int(stamp_ns))

    def answer_stamps(self) -> list[int]:
        with self._lock:
            return sorted(self.answers)

    def diagnostics_since(self, since_s: float) -> list[Diagnostics]:
        with self._lock:
            return [d for d in self.diagnostics if d.received_s >= since_s]

    def latest_diagnostics(self) -> Diagnostics | None:
        with self._lock:
            return self.diagnostics[-1] if self.diagnostics else None

    def wait_diagnostics(self, condition, timeout: float, what: str) -> Diagnostics:
        """The first diagnostics arriving from now on for which ``condition(d)`` holds."""
        since = time.monotonic()
        return self.wait_until(
            lambda: next((d for d in self.diagnostics_since(since) if condition(d)), None), timeout, what
        )

    def set_parameters(self, timeout: float = 10.0, **values) -> list:
        """Set node parameters through its set_parameters service; returns the SetParametersResult list."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        if not self._set_client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"/{self.node_name}/set_parameters is not available")
        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        )
        future = self._set_client.call_async(request)
        self.wait_until(future.done, timeout, "the set_parameters answer")
        return list(future.result().results)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self._thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> NodeDriver:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def stop_quietly(process: NodeProcess | None, sig=signal.SIGINT) -> int | None:
    """``process.stop(sig)`` when a process was started, else None (for ``finally`` blocks)."""
    return None if process is None or process.process is None else process.stop(sig)
