"""This process's side of a ``starmap_node`` over DDS on loopback: feed it frames, collect its answers.

One client for the soak harness (``starmap_ros.tools.soak``), the node benchmark (``bench.node_overhead``) and
the tests that talk to a node process. ``NodeDriver`` is an rclpy context on the node's domain whose executor
spins in a background thread, with publishers on the node's inputs (``/image`` and ``/detections``, a
box-table PointCloud2, by default) and subscriptions to the node's ``~/poses`` (one answer per processed frame)
and ``/diagnostics``; ``subscribe`` adds any other topic (the node's keypoints, markers, raw bytes for a
byte-wise comparison) as an ``Inbox``, and the parameter services are one call each. The node process itself
is ``node_process.NodeProcess``.

Times: stamps are integer nanoseconds of the system clock (the node's ROS clock without sim time), answers
and inbox messages are timed with ``time.time_ns()`` on arrival, diagnostics with ``time.monotonic()``
seconds.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from starmap_ros.ros.image_codec import array_to_image
from starmap_ros.ros.pointcloud import BOX_TABLE_DTYPE, structured_to_pointcloud2
from starmap_ros.tools.node_process import NODE_NAME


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


def stamped_image(image: np.ndarray, stamp_ns: int, encoding: str = "rgb8",
                  frame_id: str = "camera_optical_frame"):
    """An rclpy sensor_msgs/Image of an (H, W, C) uint8 array with this stamp and frame."""
    msg = array_to_image(image, encoding)
    msg.header.frame_id = frame_id
    set_stamp(msg.header, stamp_ns)
    return msg


def stamped_box_table(table: np.ndarray, stamp_ns: int, frame_id: str = "camera_optical_frame"):
    """An rclpy box-table PointCloud2 of a structured array (BOX_TABLE_DTYPE, or any fields) with this stamp."""
    from std_msgs.msg import Header

    header = Header(frame_id=frame_id)
    set_stamp(header, stamp_ns)
    return structured_to_pointcloud2(table, header)


def stamp_of(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


@dataclass(frozen=True)
class Diagnostics:
    """One /diagnostics status of the node: arrival (monotonic s), level (0 OK, 1 WARN, 2 ERROR), message,
    its key/value pairs and the status name."""

    received_s: float
    level: int
    message: str
    values: dict
    name: str = ""

    def count(self, key: str) -> int:
        """An integer value (0 when absent), e.g. ``count("dropped_bad_image")``."""
        return int(float(self.values.get(key, "0")))


class Inbox:
    """Messages of one topic as they arrive (filled by the driver's spin thread): (arrival ns, message)."""

    def __init__(self):
        self._lock = threading.Lock()
        self._items: list[tuple[int, object]] = []

    def put(self, msg) -> None:
        arrival = time.time_ns()
        with self._lock:
            self._items.append((arrival, msg))

    def messages(self) -> list:
        with self._lock:
            return [msg for _, msg in self._items]

    def by_stamp(self) -> dict[int, list]:
        """Header stamp (ns) -> the messages with that stamp, in arrival order (not for raw subscriptions)."""
        grouped: dict[int, list] = {}
        for msg in self.messages():
            grouped.setdefault(stamp_of(msg), []).append(msg)
        return grouped

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


class NodeDriver:
    """This process's side of the node's topics (see the module docstring). Use as a context manager."""

    def __init__(self, domain_id: int, node_name: str = NODE_NAME, frame_id: str = "camera_optical_frame",
                 image_topic: str = "/image", detections_topic: str = "/detections"):
        """``node_name``: the node's name, with its namespace if any ("cam/starmap_node"); the topics are the
        node's inputs as remapped (publishers are reliable, depth 5)."""
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import Image, PointCloud2

        self.frame_id = frame_id
        self.node_path = "/" + node_name.strip("/")
        self.node_name = self.node_path.rsplit("/", 1)[1]
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read by rcl at init: stay on this host
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(domain_id))
        self.node = rclpy.create_node("starmap_test_driver", context=self.context)
        self._lock = threading.Lock()
        self.answers: dict[int, tuple[int, int]] = {}  # stamp ns -> (arrival time ns, poses in the frame)
        self.diagnostics: list[Diagnostics] = []
        self.image_pub = self.node.create_publisher(Image, image_topic, QoSProfile(depth=5))
        self.detections_pub = self.node.create_publisher(PointCloud2, detections_topic, QoSProfile(depth=5))
        self.node.create_subscription(PoseArray, f"{self.node_path}/poses", self._on_poses, QoSProfile(depth=200))
        self.node.create_subscription(
            DiagnosticArray, "/diagnostics", self._on_diagnostics, QoSProfile(depth=50)
        )
        self._clients: dict[str, object] = {}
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
                    status.name,
                )
                with self._lock:
                    self.diagnostics.append(record)

    # --- publishing --------------------------------------------------------------------------------------
    def image_message(self, image: np.ndarray, stamp_ns: int, encoding: str = "rgb8"):
        return stamped_image(image, stamp_ns, encoding, self.frame_id)

    def detections_message(self, table: np.ndarray, stamp_ns: int):
        return stamped_box_table(table, stamp_ns, self.frame_id)

    def publish(self, image_msg=None, detections_msg=None, stamp_ns: int | None = None) -> int | None:
        """Publish prepared messages (detections first, as a detector that answers quickly would); with
        ``stamp_ns`` both headers get that stamp first. Returns the stamp given."""
        for msg in (image_msg, detections_msg):
            if msg is not None and stamp_ns is not None:
                set_stamp(msg.header, stamp_ns)
        if detections_msg is not None:
            self.detections_pub.publish(detections_msg)
        if image_msg is not None:
            self.image_pub.publish(image_msg)
        return stamp_ns

    def subscribe(self, msg_type, topic: str, qos=None, raw: bool = False) -> Inbox:
        """An Inbox filled with ``topic``'s messages (``qos``: a QoSProfile, default reliable depth 10;
        ``raw``: serialised bytes instead of messages)."""
        from rclpy.qos import QoSProfile

        inbox = Inbox()
        self.node.create_subscription(msg_type, topic, inbox.put, qos or QoSProfile(depth=10), raw=raw)
        return inbox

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
        """Wait until the node subscribes to this driver's image and detections topics."""
        self.wait_until(
            lambda: (
                self.image_pub.get_subscription_count() > 0
                and self.detections_pub.get_subscription_count() > 0
            ),
            timeout,
            f"the node's subscriptions to {self.image_pub.topic_name} and {self.detections_pub.topic_name}",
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

    def _call(self, service_type, name: str, request, timeout: float):
        """Call the node's service ``~/<name>`` and return the response (TimeoutError when it does not
        answer)."""
        client = self._clients.get(name)
        if client is None:
            client = self._clients[name] = self.node.create_client(service_type, f"{self.node_path}/{name}")
        if not client.wait_for_service(timeout_sec=timeout):
            raise TimeoutError(f"{self.node_path}/{name} is not available")
        future = client.call_async(request)
        self.wait_until(future.done, timeout, f"the {name} answer")
        return future.result()

    def set_parameters(self, timeout: float = 10.0, **values) -> list:
        """Set node parameters through its set_parameters service; returns the SetParametersResult list."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        request = SetParameters.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        )
        return list(self._call(SetParameters, "set_parameters", request, timeout).results)

    def get_parameters(self, *names: str, timeout: float = 10.0) -> dict:
        """The node's current values of ``names`` (Python values) through its get_parameters service."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        answer = self._call(GetParameters, "get_parameters", GetParameters.Request(names=list(names)), timeout)
        return {name: parameter_value_to_python(value) for name, value in zip(names, answer.values)}

    def list_parameters(self, timeout: float = 10.0) -> set[str]:
        """Every parameter name the node has declared (its list_parameters service)."""
        from rcl_interfaces.srv import ListParameters

        return set(self._call(ListParameters, "list_parameters", ListParameters.Request(), timeout).result.names)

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

