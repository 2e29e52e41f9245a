"""The rclpy node ``starmap_node``: images (+ detection boxes) in, keypoints and orientations out.

Run: ``python -m starmap_ros.ros.node --ros-args --params-file config/starmap.yaml`` (or the console script
``starmap_node``, or ``ros2 launch starmap_ros starmap.launch.py`` in a ROS workspace).

Topics (relative names, so namespaces and remapping work):
- in: ``image`` (sensor_msgs/Image), ``detections`` (vision_msgs/Detection2DArray or a box-table PointCloud2,
  parameter ``detections_type``; ``none`` = each image is one object), ``camera_info`` with use_camera_info.
  Sensor-data QoS (best effort) by default; ``qos_overrides./<topic>.subscription.*`` parameters change it
  (``qos``).
- out (reliable, the image's header): ``~/keypoints`` PointCloud2, ``~/pose`` PoseStamped per object with an
  estimate, ``~/poses`` PoseArray per frame (zero quaternion = no estimate), ``~/markers`` and
  ``~/debug_image`` (built only when subscribed or asked for; ``publishers``), ``/diagnostics``.

This module is the wiring; the parts are: ``node_startup`` (settings, model, detections type),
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

import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from starmap_ros.ros.diagnostics import NodeStats, diagnostic_array
from starmap_ros.ros.inference_worker import FrameProcessor, InferenceWorker
from starmap_ros.ros.node_startup import (
    StartupError,
    detections_interface,
    load_model,
    read_settings,
    warn_unknown_parameters,
)
from starmap_ros.ros.parameters import PARAMETERS, SPECS
from starmap_ros.ros.publishers import ResultPublishers
from starmap_ros.ros.qos import message_class, output_publisher, subscribe_input
from starmap_ros.ros.reporting import Reporter
from starmap_ros.ros.result_messages import PinholeCamera
from starmap_ros.runtime.input_gate import DROP_REASONS, InputGate, jump_message, stamp_to_ns
from starmap_ros.runtime.pipeline import StarMapPipeline

__all__ = ["NODE_NAME", "StarMapNode", "StartupError", "main"]

NODE_NAME = "starmap_node"


class StarMapNode(Node):
    """See the module docstring. Raises StartupError when it cannot start.

    argv: the command line the ROS context was initialised with (default ``sys.argv``), read only to warn
    about misspelt parameter names; other keyword arguments go to rclpy's Node.
    """

    def __init__(self, argv=None, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        given_args = list(sys.argv if argv is None else argv) if kwargs.get("use_global_arguments", True) else []
        given_args += list(kwargs.get("cli_args") or [])
        try:
            self._setup(kwargs.get("parameter_overrides"), given_args)
        except StartupError:
            self.destroy_node()
            raise

    def _setup(self, overrides, argv) -> None:
        self._settings = settings = read_settings(self)
        warn_unknown_parameters(self, overrides, argv)
        self._detections_type, boxes_from = detections_interface(settings.detections_type)
        self._session = load_model(settings)
        self._stats = NodeStats()
        self._reporter = Reporter(self._stats, self.get_logger())
        self._gate = InputGate.by_stamp(settings.sync_slop, settings.sync_queue_size) \
            if self._detections_type is not None else InputGate(None)
        self._gate_seen: dict[str, int] = {}
        self._camera: PinholeCamera | None = None
        self._pipeline = StarMapPipeline(self._session, settings.decode_config(), settings.class_name_map)
        process = FrameProcessor(self._pipeline, boxes_from, ResultPublishers(self), self._reporter,
                                 settings=lambda: self._settings, camera=lambda: self._camera,
                                 now_ns=lambda: self.get_clock().now().nanoseconds)
        self._pub_diagnostics = output_publisher(self, message_class("DiagnosticArray"), "/diagnostics",
                                                 warn_incompatible=False)
        self._create_subscriptions()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self._diagnostics_timer = self.create_timer(settings.diagnostics_period, self._publish_diagnostics)
        self._worker = InferenceWorker(process, self._reporter, running=self.context.ok)
        self.get_logger().info(
            f"{NODE_NAME} ready: model {self._session.path} ({settings.precision}, input "
            f"{self._session.input_size} px, grid {self._session.output_size}), detections_type "
            f"{settings.detections_type}, subscribed to {self.resolve_topic_name('image')}")

    def _create_subscriptions(self) -> None:
        group = MutuallyExclusiveCallbackGroup()  # one input callback at a time: the gate sees arrival order
        subscribe_input(self, message_class("Image"), "image", self._on_image, group)
        if self._detections_type is not None:
            subscribe_input(self, self._detections_type, "detections", self._on_detections, group)
        if self._settings.use_camera_info:
            subscribe_input(self, message_class("CameraInfo"), "camera_info", self._on_camera_info, group)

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
        self._stats.received("camera_info")
        try:
            self._camera = PinholeCamera.from_camera_info(msg)
        except ValueError as error:
            self._reporter.error("bad_camera_info", str(error))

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
        counts = self._gate.counts()
        for reason in DROP_REASONS:  # the gate's totals since the last report become counted drops
            self._stats.dropped(reason, counts[reason] - self._gate_seen.get(reason, 0))
            self._gate_seen[reason] = counts[reason]
        snap = self._stats.snapshot()
        queued_images, queued_detections = self._gate.pending()
        snap["pending_images"] = queued_images + self._in_flight
        snap["pending_detections"] = queued_detections
        stamp = self.get_clock().now().to_msg()
        self._pub_diagnostics.publish(diagnostic_array(snap, stamp, f"{self.get_name()}: StarMap pipeline",
                                                       self.get_fully_qualified_name()))

    def close(self) -> None:
        """Stop the worker (waits for the frame in progress)."""
        if getattr(self, "_worker", None) is not None:
            self._worker.close()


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
    except RuntimeError as error:  # rclpy.init raises RuntimeError (rcl's RCLError) for bad ROS arguments
        # a malformed or missing --params-file, or a bad remapping, ends here
        rclpy.logging.get_logger(NODE_NAME).error(
            f"{NODE_NAME} cannot start: bad ROS arguments: {error} (check that the --params-file exists and "
            f"is valid YAML in the ros__parameters layout of config/starmap.yaml)")
        return 1
    node, executor, status = None, None, 0
    try:
        node = StarMapNode(argv=argv)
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
