"""The rclpy node ``starmap_node``: images (+ detection boxes) in, keypoints and orientations out.

Run: ``python -m starmap_ros.ros.node --ros-args --params-file config/starmap.yaml`` (or the console script
``starmap_node``, or ``ros2 launch starmap_ros starmap.launch.py`` in a ROS workspace).

Topics (relative names, so namespaces and remapping work):
- in: ``image`` (sensor_msgs/Image), ``detections`` (vision_msgs/Detection2DArray or a box-table PointCloud2,
  parameter ``detections_type``; ``none`` = each image is one object), ``camera_info`` with use_camera_info.
  Sensor-data QoS (best effort) by default; ``qos_overrides./<topic>.subscription.*`` parameters change it.
- out (reliable, the image's header): ``~/keypoints`` PointCloud2, ``~/pose`` PoseStamped per object with an
  estimate, ``~/poses`` PoseArray per frame (zero quaternion = no estimate), ``~/markers`` and
  ``~/debug_image`` (built only when subscribed or asked for), ``/diagnostics``. See result_messages for the
  position convention.

Threads: a SingleThreadedExecutor runs the subscriptions, the parameter callbacks and the diagnostics timer,
all short: the subscriptions only pair messages (the synchroniser's lock is held just for that) and put the
pair in a LatestFrameSlot. A separate worker thread takes the newest frame and runs the pipeline (ONNX Runtime
releases the GIL), so parameters, diagnostics and the inputs stay live during inference and frames arriving
meanwhile replace each other (counted). One executor thread, not a MultiThreadedExecutor: on 2 cores that
executor's own Python wait loop took the GIL from the worker and lost half the frames at 30 Hz (make soak).

Stamps: an image or detection set stamped 0 or more than MAX_FUTURE_STAMP_S ahead of the node's clock is
dropped with a warning (one such pair would make every later message stale); a stamp STAMP_JUMP_S (or twice
sync_slop) behind the last paired one restarts the pairing (publisher restarted, bag looped). Every received
image ends as a published frame or a counted drop (diagnostics.IMAGE_DROP_REASONS), or is still pending.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_policy_name_from_kind, qos_profile_sensor_data
from rclpy.qos_overriding_options import QoSOverridingOptions

from starmap_ros.ros.detection_messages import boxes_from_box_table, boxes_from_detection2d_array
from starmap_ros.ros.diagnostics import NodeStats, diagnostic_array
from starmap_ros.ros.image_codec import image_to_array
from starmap_ros.ros.parameters import PARAMETERS, SPECS, declare_parameters
from starmap_ros.ros.result_messages import (
    PinholeCamera,
    debug_image_message,
    keypoints_message,
    marker_array_message,
    pose_array_message,
    pose_stamped_messages,
)
from starmap_ros.runtime.input_gate import LatestFrameSlot, StampSynchronizer, stamp_problem, stamp_to_ns
from starmap_ros.runtime.pipeline import StarMapPipeline
from starmap_ros.runtime.session import ModelLoadError, StarMapSession

NODE_NAME = "starmap_node"
THROTTLE_S = 5.0
OUTPUT_QOS = QoSProfile(depth=10)
MAX_FUTURE_STAMP_S = 10.0  # s; clocks of one robot agree far better, a larger lead is a broken stamp
STAMP_JUMP_S = 2.0  # s; a stamp this far behind the last paired one is a restart, not a late message
STAMP_ADVICE = {
    "zero_stamp": "its header stamp is 0 (the publisher does not stamp its messages): stamps pair images "
                  "with detections and date the outputs, so fill header.stamp in the driver",
    "future_stamp": "its header stamp is {ahead:.1f} s ahead of this node's clock (limit {limit:g} s): "
                    "synchronise the clocks (e.g. chrony), or use sim time in every node",
}


class StartupError(RuntimeError):
    """The node cannot start (bad parameter, missing model or message package); the text says what to do."""


def detections_interface(kind: str):
    """(message class, converter to Boxes) for ``detections_type``; (None, None) for "none"."""
    if kind == "box_table":
        from sensor_msgs.msg import PointCloud2

        return PointCloud2, boxes_from_box_table
    if kind == "vision_msgs":
        try:
            from vision_msgs.msg import Detection2DArray
        except ImportError as error:
            raise StartupError("detections_type is 'vision_msgs' but the vision_msgs package is not "
                               "installed: install it (ros-jazzy-vision-msgs), or set detections_type to "
                               "'box_table' (a PointCloud2 box table) or 'none' (the whole image is one "
                               "object)") from error
        return Detection2DArray, boxes_from_detection2d_array
    return None, None


class StarMapNode(Node):
    """See the module docstring. Raises StartupError when it cannot start."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        try:
            self._setup()
        except StartupError:
            self.destroy_node()
            raise

    def _setup(self) -> None:
        try:
            self._settings = declare_parameters(self)
        except InvalidParameterTypeException as error:
            hint = "write floats with a decimal point, e.g. 2.0" if "'INTEGER', expecting type 'DOUBLE'" in \
                str(error) else "give it a value of the declared type, as in config/starmap.yaml"
            raise StartupError(f"invalid parameter type: {error} ({hint})") from error
        except (ValueError, ParameterException) as error:
            raise StartupError(f"invalid parameters: {error}") from error
        settings = self._settings
        self._warn_unknown_parameters()
        self._detections_type, self._boxes_from = detections_interface(settings.detections_type)
        self._session = self._load_model()
        self._pipeline = StarMapPipeline(self._session, settings.decode_config(), settings.class_name_map)
        self._stats = NodeStats()
        self._slot = LatestFrameSlot()
        self._sync = StampSynchronizer(settings.sync_slop, settings.sync_queue_size,
                                       reset_after_s=max(STAMP_JUMP_S, 2.0 * settings.sync_slop)) \
            if self._detections_type is not None else None
        self._sync_seen: dict[str, int] = {}
        self._sync_resets = 0
        self._in_flight = 0  # images in the slot or in the worker
        self._in_flight_lock = threading.Lock()
        self._last_logged: dict[str, float] = {}
        self._camera: PinholeCamera | None = None
        self._create_publishers()
        self._create_subscriptions()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._diagnostics_timer = self.create_timer(settings.diagnostics_period, self._publish_diagnostics)
        self._stop = threading.Event()
        self._worker = threading.Thread(target=self._work, name="starmap_inference", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"{NODE_NAME} ready: model {self._session.path} ({settings.precision}, input "
            f"{self._session.input_size} px, grid "
            f"{self._session.output_size}), detections_type {settings.detections_type}, "
            f"subscribed to {self.resolve_topic_name('image')}")

    def _warn_unknown_parameters(self) -> None:
        """A misspelt name in a params file or -p is otherwise ignored in silence (rclpy drops undeclared
        overrides), leaving the default in force."""
        builtin = ("use_sim_time", "start_type_description_service")
        overrides = getattr(self, "_parameter_overrides", {})
        unknown = sorted(name for name in overrides if name not in SPECS and name not in builtin
                         and not name.startswith("qos_overrides."))
        if unknown:
            self.get_logger().warning(f"ignoring unknown parameter(s) {unknown}: check the spelling against "
                                      f"config/starmap.yaml (their defaults stay in force)")

    def _load_model(self) -> StarMapSession:
        settings = self._settings
        try:
            path = settings.model_file()
            session = StarMapSession(path, threads=settings.threads)
        except (FileNotFoundError, ModelLoadError) as error:
            raise StartupError(f"cannot load the model (parameter model_path = '{settings.model_path}', "
                               f"precision = '{settings.precision}'): {error}") from error
        if settings.input_size and settings.input_size != session.input_size:
            raise StartupError(f"parameter input_size = {settings.input_size} but the model {path} takes "
                               f"{session.input_size} px crops: set input_size to 0 or {session.input_size}")
        return session

    def _create_publishers(self) -> None:
        events = PublisherEventCallbacks(incompatible_qos=self._incompatible_qos("publisher"))
        self._pub_keypoints = self.create_publisher(_msg("PointCloud2"), "~/keypoints", OUTPUT_QOS,
                                                    event_callbacks=events)
        self._pub_pose = self.create_publisher(_msg("PoseStamped"), "~/pose", OUTPUT_QOS,
                                               event_callbacks=events)
        self._pub_poses = self.create_publisher(_msg("PoseArray"), "~/poses", OUTPUT_QOS,
                                                event_callbacks=events)
        self._pub_markers = self.create_publisher(_msg("MarkerArray"), "~/markers", OUTPUT_QOS,
                                                  event_callbacks=events)
        self._pub_debug = self.create_publisher(_msg("Image"), "~/debug_image", OUTPUT_QOS,
                                                event_callbacks=events)
        self._pub_diagnostics = self.create_publisher(_msg("DiagnosticArray"), "/diagnostics", OUTPUT_QOS)

    def _subscribe(self, msg_type, topic: str, callback) -> None:
        self.create_subscription(
            msg_type, topic, callback, qos_profile_sensor_data, callback_group=self._input_group,
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._incompatible_qos("subscription")),
            qos_overriding_options=QoSOverridingOptions.with_default_policies())

    def _create_subscriptions(self) -> None:
        self._input_group = MutuallyExclusiveCallbackGroup()
        self._subscribe(_msg("Image"), "image", self._on_image)
        if self._detections_type is not None:
            self._subscribe(self._detections_type, "detections", self._on_detections)
        if self._settings.use_camera_info:
            self._subscribe(_msg("CameraInfo"), "camera_info", self._on_camera_info)

    def _incompatible_qos(self, kind: str):
        advice = {
            "subscription": "inputs are best effort + volatile by default (they hear reliable and "
                            "best-effort publishers); the qos_overrides./<topic>.subscription.* parameters "
                            "change them",
            "publisher": "outputs are reliable + volatile, depth 10: subscribe with volatile durability",
        }[kind]

        def warn(info) -> None:
            policy = qos_policy_name_from_kind(info.last_policy_kind)
            self.get_logger().warning(
                f"a {kind} of this node has {info.total_count} incompatible QoS peer(s) (policy {policy}): "
                f"nothing flows between them; {advice}", throttle_duration_sec=THROTTLE_S)
        return warn

    # --- input callbacks: pairing only, never inference -------------------------------------------------
    def _on_image(self, msg) -> None:
        self._stats.received("images")
        stamp = self._checked_stamp("image", msg)
        if stamp is None:
            return
        if self._sync is None:
            self._enqueue(msg, None)
            return
        self._enqueue_pairs(self._sync.add_image(stamp, msg))

    def _on_detections(self, msg) -> None:
        self._stats.received("detections")
        stamp = self._checked_stamp("detections", msg)
        if stamp is not None:
            self._enqueue_pairs(self._sync.add_detections(stamp, msg))

    def _checked_stamp(self, kind: str, msg) -> int | None:
        """The message's stamp in ns, or None after counting and warning about a zero or future stamp."""
        stamp = stamp_to_ns(msg.header.stamp)
        now = self.get_clock().now().nanoseconds
        problem = stamp_problem(stamp, now, MAX_FUTURE_STAMP_S)
        if problem is None:
            return stamp
        advice = STAMP_ADVICE[problem].format(ahead=(stamp - now) / 1e9, limit=MAX_FUTURE_STAMP_S)
        self._warn(f"{kind}_{problem}", f"{kind} dropped: {advice}")
        return None

    def _enqueue_pairs(self, pairs) -> None:
        if self._sync.resets != self._sync_resets:
            self._sync_resets = self._sync.resets
            self._warn("stamp_jump", f"stamps jumped back by {self._sync.last_jump_s:.1f} s (publisher "
                                     f"restarted or bag looped): pairing restarted, queued messages dropped",
                       count=False)
        for image, detections, _ in pairs:
            self._enqueue(image, detections)

    def _on_camera_info(self, msg) -> None:
        self._stats.received("camera_info")
        try:
            self._camera = PinholeCamera.from_camera_info(msg)
        except ValueError as error:
            self._report("bad_camera_info", str(error))

    def _enqueue(self, image, detections) -> None:
        with self._in_flight_lock:
            replaced = self._slot.put((image, detections))
            if not replaced:
                self._in_flight += 1
        if replaced:
            self._stats.dropped("frame_replaced")

    # --- worker ------------------------------------------------------------------------------------------
    def _work(self) -> None:
        while not self._stop.is_set():
            item = self._slot.take(timeout=0.2)
            if item is None:
                continue
            try:
                self._process(*item)
            except Exception as error:  # the node must survive any single frame
                if not self.context.ok():
                    return  # shutting down: the frame in progress could not be published, nothing failed
                self._report("frame_failed", f"frame failed: {type(error).__name__}: {error}")
            finally:
                with self._in_flight_lock:
                    self._in_flight -= 1

    def _should_log(self, key: str) -> bool:
        """Throttle per reason (rclpy throttles per call site, which would hide one reason behind another)."""
        now = time.monotonic()
        if now - self._last_logged.get(key, -THROTTLE_S) < THROTTLE_S:
            return False
        self._last_logged[key] = now
        return True

    def _report(self, reason: str, message: str) -> None:
        self._stats.dropped(reason)
        self._stats.error(message)
        if self._should_log(reason):
            self.get_logger().error(message)

    def _warn(self, reason: str, message: str, count: bool = True) -> None:
        if count:
            self._stats.dropped(reason)
        self._stats.warning(message)
        if self._should_log(reason):
            self.get_logger().warning(message)

    def _process(self, image_msg, detections_msg) -> None:
        settings = self._settings
        try:
            image = image_to_array(image_msg)
        except ValueError as error:
            self._report("bad_image", f"image rejected: {error}")
            return
        boxes = None
        if detections_msg is not None:
            try:
                boxes = self._boxes_from(detections_msg)
            except ValueError as error:
                self._report("bad_detections", f"detections rejected: {error}")
                return
        self._pipeline.class_names = settings.class_name_map
        frame = self._pipeline.process(image, boxes, settings.decode_config())
        for reason, count in frame.dropped.items():
            self._stats.dropped("box_" + reason, count)
        if frame.non_finite_crops:
            message = (f"the model's output holds NaN or inf for {frame.non_finite_crops} of "
                       f"{len(frame.objects)} object(s); those values are ignored, but the model is broken "
                       f"(re-export it, check quantisation)")
            self._stats.error(message)
            if self._should_log("non_finite_output"):
                self.get_logger().error(message)
        self._publish(image, image_msg.header, frame, settings)

    def _publish(self, image, header, frame, settings) -> None:
        camera = self._camera if self._camera is not None else PinholeCamera.assumed(image.shape)
        sizes = settings.object_size_map
        self._pub_keypoints.publish(keypoints_message(frame, header))
        for pose in pose_stamped_messages(frame, header, camera, sizes):
            self._pub_pose.publish(pose)
        self._pub_poses.publish(pose_array_message(frame, header, camera, sizes))
        if settings.publish_markers or self._pub_markers.get_subscription_count():
            self._pub_markers.publish(marker_array_message(frame, header, camera, sizes))
        if settings.publish_debug_image or self._pub_debug.get_subscription_count():
            self._pub_debug.publish(debug_image_message(image, frame, header))
        latency_ms = (self.get_clock().now().nanoseconds - stamp_to_ns(header.stamp)) / 1e6
        self._stats.frame(len(frame.objects), frame.num_estimates, frame.timing.model_ms, latency_ms)

    # --- parameters and diagnostics ------------------------------------------------------------------------
    def _check_parameters(self, parameters) -> SetParametersResult:
        changes = {p.name: p.value for p in parameters if p.name in SPECS}
        try:
            self._settings.with_values(changes)
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters) -> None:
        changes = {p.name: p.value for p in parameters if p.name in SPECS}
        if changes:
            # one reference swap: the worker picks the new settings up at its next frame
            self._settings = self._settings.with_values(changes)
            self.get_logger().info(f"parameters changed: {changes}")

    def _publish_diagnostics(self) -> None:
        if self._sync is not None:
            for reason, count in self._sync.counters().items():
                if reason != "matched":
                    self._stats.dropped("sync_" + reason, count - self._sync_seen.get(reason, 0))
                    self._sync_seen[reason] = count
        snap = self._stats.snapshot()
        queued_images, queued_detections = self._sync.pending() if self._sync is not None else (0, 0)
        with self._in_flight_lock:
            snap["pending_images"] = queued_images + self._in_flight
        snap["pending_detections"] = queued_detections
        stamp = self.get_clock().now().to_msg()
        self._pub_diagnostics.publish(diagnostic_array(snap, stamp, f"{self.get_name()}: StarMap pipeline",
                                                       self.get_fully_qualified_name()))

    def close(self) -> None:
        """Stop the worker (waits for the frame in progress)."""
        if getattr(self, "_worker", None) is not None:
            self._stop.set()
            self._slot.close()
            self._worker.join(timeout=10.0)


def _msg(name: str):
    """Message classes by short name (imported here so module import stays cheap for --help)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, PoseStamped
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from visualization_msgs.msg import MarkerArray

    return {"DiagnosticArray": DiagnosticArray, "PoseArray": PoseArray, "PoseStamped": PoseStamped,
            "CameraInfo": CameraInfo, "Image": Image, "PointCloud2": PointCloud2,
            "MarkerArray": MarkerArray}[name]


def _parse_cli(argv) -> None:
    lines = [f"  {p.name} (default {p.default!r}{', read-only' if p.read_only else ''}): {p.description}"
             for p in PARAMETERS]
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="StarMap keypoints and viewpoints for detected objects (ROS 2 node). Configure it with "
                    "ROS parameters: --ros-args --params-file config/starmap.yaml -p name:=value",
        epilog="parameters:\n" + "\n".join(lines))
    parser.parse_args(argv)


def main(args=None) -> int:
    """Entry point of ``starmap_node`` / ``python -m starmap_ros.ros.node``; returns the exit status."""
    argv = sys.argv if args is None else args
    try:
        _parse_cli(rclpy.utilities.remove_ros_args(argv)[1:])
        rclpy.init(args=argv)
    except _rclpy.RCLError as error:
        # a malformed or missing --params-file, or a bad remapping, ends here
        rclpy.logging.get_logger(NODE_NAME).error(
            f"{NODE_NAME} cannot start: bad ROS arguments: {error} (check that the --params-file exists and "
            f"is valid YAML in the ros__parameters layout of config/starmap.yaml)")
        return 1
    node, executor, status = None, None, 0
    try:
        node = StarMapNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except StartupError as error:
        rclpy.logging.get_logger(NODE_NAME).error(f"{NODE_NAME} cannot start: {error}")
        status = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.close()
            # after Ctrl-C the context is already shut down and the node's logger can no longer reach rosout
            print(f"[{NODE_NAME}] stopped", file=sys.stderr, flush=True)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
