"""The rclpy node ``starmap_node``: images (+ detection boxes) in, keypoints and orientations out.

Run: ``python -m starmap_ros.ros.node --ros-args --params-file config/starmap.yaml`` (or the console script
``starmap_node``, or ``ros2 launch starmap_ros starmap.launch.py`` in a ROS workspace).

Topics (relative names, so namespaces and remapping work):
- in: ``image`` (sensor_msgs/Image), or with ``image_transport: compressed`` ``<image>/compressed``
  (sensor_msgs/CompressedImage, the resolved image topic + "/compressed" as image_transport names it),
  ``detections`` (vision_msgs/Detection2DArray or a box-table PointCloud2, parameter ``detections_type``;
  ``none`` = each image is one object), ``camera_info`` with use_camera_info (perspective-correct crops:
  ``camera``). Sensor-data QoS (best effort) by default; ``qos_overrides./<topic>.subscription.*`` parameters
  change it (``qos``).
- out (reliable, the image's header), every one from the refined frame (``runtime.refine``: the filtered
  orientation with ``temporal_filter: so3``; an estimate below ``min_confidence`` is "no estimate" everywhere):
  ``~/detections`` Detection3DArray (the primary output, where vision_msgs is importable; score = the
  orientation confidence, rotation covariance block filled, when a confidence model is loaded),
  ``~/keypoints`` PointCloud2 (with x, y, z), ``~/pose`` PoseStamped per object with an estimate, ``~/poses``
  PoseArray per frame (zero quaternion = no estimate), ``~/markers`` and ``~/debug_image`` (built only when
  subscribed or asked for), ``/tf`` with publish_tf (``publishers``), ``/diagnostics`` (with the confidence
  model in use and the count of estimates hidden by min_confidence).

``StarMapNodeBase`` holds the behaviour in steps (declare, load, start I/O, and back) so that the managed
``lifecycle_node.StarMapLifecycleNode`` shares it; ``StarMapNode`` runs them all at construction.

This module is the wiring; the parts are: ``node_startup`` (settings, model, detections type), ``camera``
(CameraInfo -> intrinsics, the frame's crop choice and its counted fallbacks),
``runtime.input_gate`` (stamp checks, pairing, jump reset, drop names: shared with the bag tools),
``inference_worker`` (the worker thread and one frame's processing), ``publishers`` (result topics),
``reporting`` (counted, throttled warnings), ``diagnostics`` (figures and /diagnostics).

Threads: a SingleThreadedExecutor runs the subscriptions, the parameter callbacks and the diagnostics timer,
all short: the subscriptions only pass messages through the input gate (its lock is held just for that) and
submit the pairs to the worker's newest-frame slot. The worker thread runs the pipeline (ONNX Runtime
releases the GIL), so parameters, diagnostics and the inputs stay live during inference and frames arriving
meanwhile replace each other (counted). One executor thread, not a MultiThreadedExecutor: on 2 cores that
executor's own Python wait loop took the GIL from the worker and lost half the frames at 30 Hz (make soak).

Stamps (the input gate's policy): an image or detection set stamped 0 or more than MAX_FUTURE_STAMP_S ahead
of the node's clock is dropped with a warning; a stamp STAMP_JUMP_S (or twice sync_slop) behind the last
paired one restarts the pairing (publisher restarted, bag looped). Every received image ends as a published
frame or a counted drop (diagnostics.IMAGE_DROP_REASONS), or is still pending.
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from starmap_ros.ros.camera import CameraSource
from starmap_ros.ros.diagnostics import NodeStats, diagnostic_array
from starmap_ros.ros.inference_worker import FrameProcessor, InferenceWorker
from starmap_ros.ros.node_startup import (
    StartupError,
    detections_interface,
    load_model,
    read_settings,
    warn_unknown_parameters,
)
from starmap_ros.ros.parameters import PARAMETERS, SPECS, frame_refiner
from starmap_ros.ros.publishers import ResultPublishers
from starmap_ros.ros.qos import message_class, output_publisher, subscribe_input
from starmap_ros.ros.reporting import Reporter
from starmap_ros.runtime.input_gate import DROP_REASONS, InputGate, jump_message, stamp_to_ns
from starmap_ros.runtime.pipeline import StarMapPipeline

__all__ = ["NODE_NAME", "StarMapNode", "StarMapNodeBase", "main"]

NODE_NAME = "starmap_node"


class StarMapNodeBase:
    """The node's behaviour, shared by ``StarMapNode`` (plain rclpy Node) and the managed
    ``lifecycle_node.StarMapLifecycleNode``, in four steps that the plain node runs at once:
    ``_declare`` (parameters, settings, counters), ``_load`` (model, pipeline, input gate, worker,
    diagnostics), ``_start_io`` (result publishers and input subscriptions), and back: ``_stop_io``,
    ``_unload``. Mixed into an rclpy Node class (``self`` is the node)."""

    def _declare(self, overrides, argv, runner=None) -> None:
        """Declare and read the parameters. runner: a model runner (``spec`` + ``run``) used instead of
        loading ``model_path`` (tests, embedding a custom model)."""
        self._settings = read_settings(self)
        warn_unknown_parameters(self, overrides, argv)
        self._detections_type, self._boxes_from = detections_interface(self._settings.detections_type)
        self._runner = runner
        self._stats = NodeStats()
        self._reporter = Reporter(self._stats, self.get_logger())
        self._gate_seen: dict[str, int] = {}
        self._subscriptions_in: list = []
        self._publishers_out = None
        self._worker = self._refiner = None
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

    def _load(self) -> None:
        """Load the model and build everything up to the worker thread; diagnostics start here."""
        settings = self._settings
        self._session = self._runner if self._runner is not None else load_model(settings)
        try:  # one refiner per node (one camera stream): its tracks live as long as the loaded model
            self._refiner = frame_refiner(settings, getattr(self._session, "path", None))
        except ValueError as error:
            raise StartupError(str(error)) from error
        self.get_logger().info(f"orientation confidence: {self._refiner.note}")
        self._gate = InputGate.by_stamp(settings.sync_slop, settings.sync_queue_size) \
            if self._detections_type is not None else InputGate(None)
        self._cameras = CameraSource(settings.use_camera_info, settings.assumed_hfov_deg)
        self._pipeline = StarMapPipeline(self._session, settings.decode_config(), settings.class_name_map)
        self._processor = FrameProcessor(self._pipeline, self._boxes_from, None, self._reporter,
                                         settings=lambda: self._settings, cameras=self._cameras,
                                         now_ns=lambda: self.get_clock().now().nanoseconds,
                                         refiner=self._refiner)
        self._pub_diagnostics = output_publisher(self, message_class("DiagnosticArray"), "/diagnostics",
                                                 warn_incompatible=False)
        self._diagnostics_timer = self.create_timer(settings.diagnostics_period, self._publish_diagnostics)
        self._worker = InferenceWorker(self._processor, self._reporter, running=self.context.ok)

    def _start_io(self) -> None:
        """Create the result publishers, then the input subscriptions (no input before outputs exist)."""
        try:
            self._publishers_out = ResultPublishers(self, self._settings.publish_tf)
        except ImportError as error:
            raise StartupError(str(error)) from error
        self._processor.publishers = self._publishers_out
        self._subscriptions_in = self._create_subscriptions()
        session = self._session
        self.get_logger().info(
            f"{NODE_NAME} ready: model {getattr(session, 'path', type(session).__name__)} "
            f"({self._settings.precision}, input {session.spec.input_size} px, grid {session.spec.output_size}), "
            f"detections_type {self._settings.detections_type}, image_transport "
            f"{self._settings.image_transport}, subscribed to {self._image_topic()}")

    def _stop_io(self, timeout_s: float = 10.0) -> None:
        """Destroy the subscriptions, let the frame in progress finish, then destroy the publishers."""
        for subscription in self._subscriptions_in:
            self.destroy_subscription(subscription)
        self._subscriptions_in = []
        deadline = time.monotonic() + timeout_s
        while self._in_flight and time.monotonic() < deadline:
            time.sleep(0.01)
        if self._publishers_out is not None:
            self._publishers_out.destroy()
            self._publishers_out = None

    def _unload(self) -> None:
        """Stop the worker and diagnostics and drop the model."""
        self.close()
        self._worker = None
        self.destroy_timer(self._diagnostics_timer)
        self.destroy_publisher(self._pub_diagnostics)
        self._session = self._pipeline = self._processor = self._refiner = None

    def _image_topic(self) -> str:
        """The resolved image topic: ``image``, or ``<image>/compressed`` (image_transport's name) after
        remapping ``image``."""
        base = self.resolve_topic_name("image")
        return base + "/compressed" if self._settings.image_transport == "compressed" else base

    def _create_subscriptions(self) -> list:
        group = MutuallyExclusiveCallbackGroup()  # one input callback at a time: the gate sees arrival order
        kind = "CompressedImage" if self._settings.image_transport == "compressed" else "Image"
        subscriptions = [subscribe_input(self, message_class(kind), self._image_topic(), self._on_image, group)]
        if self._detections_type is not None:
            subscriptions.append(subscribe_input(self, self._detections_type, "detections", self._on_detections,
                                                 group))
        if self._settings.use_camera_info:
            subscriptions.append(subscribe_input(self, message_class("CameraInfo"), "camera_info",
                                                 self._on_camera_info, group))
        return subscriptions

    @property
    def _in_flight(self) -> int:
        """Images in the worker's slot or in inference (0 before the worker exists)."""
        worker = getattr(self, "_worker", None)
        return worker.in_flight if worker is not None else 0

    # --- input callbacks: gate and hand-off only, never inference -----------------------------------------
    def _on_image(self, msg) -> None:
        self._stats.received("images")
        now = self.get_clock().now().nanoseconds
        self._admitted("image", self._gate.add_image(stamp_to_ns(msg.header.stamp), now, msg))

    def _on_detections(self, msg) -> None:
        self._stats.received("detections")
        now = self.get_clock().now().nanoseconds
        self._admitted("detections", self._gate.add_detections(stamp_to_ns(msg.header.stamp), now, msg))

    def _admitted(self, stream: str, admission) -> None:
        """Warn about what the gate dropped or restarted (it counts them), then submit its pairs."""
        if admission.advice is not None:
            self._reporter.warn(admission.dropped, f"{stream} dropped: {admission.advice}", count=False)
        if admission.jump_s is not None:
            self._reporter.warn("stamp_jump", jump_message(admission.jump_s), count=False)
        for image, detections, _ in admission.pairs:
            self._worker.submit(image, detections)

    def _on_camera_info(self, msg) -> None:
        """Keep the latest CameraInfo; it is checked per frame against the image (``camera.CameraSource``),
        so a bad one is a counted fallback to the affine crop, named in the error."""
        self._stats.received("camera_info")
        self._cameras.update(msg)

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
            refiner = self._refiner
            if "min_confidence" in changes and self._settings.min_confidence > 0 and refiner is not None \
                    and refiner.model is None:
                self.get_logger().warning("min_confidence has no effect: no confidence model is loaded "
                                          f"({refiner.note})")

    def _publish_diagnostics(self) -> None:
        counts = self._gate.counts()
        for reason in DROP_REASONS:  # the gate's totals since the last report become counted drops
            self._stats.dropped(reason, counts[reason] - self._gate_seen.get(reason, 0))
            self._gate_seen[reason] = counts[reason]
        snap = self._stats.snapshot()
        queued_images, queued_detections = self._gate.pending()
        snap["pending_images"] = queued_images + self._in_flight
        snap["pending_detections"] = queued_detections
        refiner = self._refiner
        snap["confidence_model"] = str(refiner.source) if refiner is not None and refiner.source else "none"
        snap["temporal_filter"] = self._settings.temporal_filter
        stamp = self.get_clock().now().to_msg()
        self._pub_diagnostics.publish(diagnostic_array(snap, stamp, f"{self.get_name()}: StarMap pipeline",
                                                       self.get_fully_qualified_name()))

    def close(self) -> None:
        """Stop the worker (waits for the frame in progress)."""
        if getattr(self, "_worker", None) is not None:
            self._worker.close()


def given_arguments(argv, kwargs) -> list:
    """The command line and constructor arguments a node was given (to warn about misspelt parameters)."""
    given = list(sys.argv if argv is None else argv) if kwargs.get("use_global_arguments", True) else []
    return given + list(kwargs.get("cli_args") or [])


class StarMapNode(StarMapNodeBase, Node):
    """See the module docstring. Raises StartupError when it cannot start.

    argv: the command line the ROS context was initialised with (default ``sys.argv``), read only to warn
    about misspelt parameter names; runner: a model runner (``spec`` + ``run``, e.g. a test's ground-truth
    network) instead of the ``model_path`` ONNX model; other keyword arguments go to rclpy's Node.
    """

    def __init__(self, argv=None, runner=None, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        try:
            self._declare(kwargs.get("parameter_overrides"), given_arguments(argv, kwargs), runner)
            self._load()
            self._start_io()
        except StartupError:
            self.close()
            self.destroy_node()
            raise


def _parse_cli(argv, prog: str = NODE_NAME) -> None:
    lines = [f"  {p.name} (default {p.default!r}{', read-only' if p.read_only else ''}): {p.description}"
             for p in PARAMETERS]
    parser = argparse.ArgumentParser(
        prog=prog, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="StarMap keypoints and viewpoints for detected objects (ROS 2 node). Configure it with "
                    "ROS parameters: --ros-args --params-file config/starmap.yaml -p name:=value",
        epilog="parameters:\n" + "\n".join(lines))
    parser.parse_args(argv)


def main(args=None, node_class=None, prog: str = NODE_NAME) -> int:
    """Entry point of ``starmap_node`` / ``python -m starmap_ros.ros.node`` (and, with the lifecycle node's
    class, of ``starmap_lifecycle_node``); returns the exit status."""
    argv = sys.argv if args is None else args
    node_class = node_class or StarMapNode
    try:
        _parse_cli(rclpy.utilities.remove_ros_args(argv)[1:], prog)
        rclpy.init(args=argv)
    except RuntimeError as error:  # rclpy.init raises RuntimeError (rcl's RCLError) for bad ROS arguments
        # a malformed or missing --params-file, or a bad remapping, ends here
        rclpy.logging.get_logger(NODE_NAME).error(
            f"{NODE_NAME} cannot start: bad ROS arguments: {error} (check that the --params-file exists and "
            f"is valid YAML in the ros__parameters layout of config/starmap.yaml)")
        return 1
    node, executor, status = None, None, 0
    try:
        node = node_class(argv=argv)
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
